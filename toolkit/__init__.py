"""touchpatch: surface patch reconstruction by touch, made checkable and usable.

Data flows one way: mesh -> sensing -> data curves -> estimate -> patch -> errors -> report.
"""

from .curves import DataCurve

__all__ = ["DataCurve"]
