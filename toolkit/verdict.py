"""Verdicts: is an answer accurate, and does it say how far it can be trusted? One rule, one place.

An estimate is judged quantity by quantity (k1, k2, the normal and, away from umbilics, the
first principal direction d1) on two questions: is its error within the tolerance of that
quantity, and is it within ``sigmas`` times the uncertainty the result itself reports? The
outcome (:data:`OUTCOMES`, best to worst):

- ``"accurate"``: every quantity within its tolerance and within ``sigmas`` x its uncertainty;
- ``"flagged"``: some quantity outside its tolerance, but every such quantity within
  ``sigmas`` x its reported uncertainty (the result warned), or only the directions wrong on
  a point the estimate reports umbilic;
- ``"overconfident"``: every quantity within its tolerance, but some error beyond ``sigmas``
  x its reported uncertainty (the value is fine, its error bar is not);
- ``"FAILURE"``: some quantity outside both (a silently wrong answer).

A patch (:func:`judge_patch`) is judged the same way on its mean distance to the true surface
inside its domain, its data residual being the uncertainty it reports; with no verification
point inside the domain it is ``"not measured"``, never an error of 0.

Used by the stability study, the sweeps' status column and ``touchpatch run``'s summary.
Units: mm, 1/mm and degrees (toolkit sign convention: convex is negative).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Sequence

import numpy as np

#: Outcomes from best to worst. ``"not measured"`` (no truth to judge against, e.g. a patch
#: with no verification point inside its domain) ranks above the errors but below every
#: judged outcome: what was not checked is never counted as accurate. ``"clear error"`` (a
#: ``ValueError`` whose message says what is wrong) and ``"crash"`` (any other exception) are
#: the outcomes of a run that raised, given by the callers that catch them.
OUTCOMES = ("accurate", "flagged", "overconfident", "not measured", "clear error", "FAILURE", "crash")


@dataclass(frozen=True)
class VerdictRule:
    """Tolerances of the verdict rule (see the module docstring).

    Attributes
    ----------
    k_rtol : float
        Tolerance of each principal curvature as a fraction of its OWN true ``|k_i|``.
    k_atol : float
        1/mm, absolute part of the curvature floor: the resolution of the near-flat cases.
    k_scale_rtol : float
        Fraction of ``max(|k1|, |k2|)`` added to the curvature floor. The three-curve solve
        couples k1 and k2, so a curvature next to a much larger one carries errors of the
        order of the large one's relative error times the large one: a zero curvature (a
        cylinder's axis) judged relative to its own zero would demand exact arithmetic.
        Tolerance of ``k_i``: ``k_rtol |k_i| + k_scale_rtol max(|k1|, |k2|) + k_atol``.
    normal_deg : float
        Tolerance of the normal, degrees.
    d1_deg : float
        Tolerance of the first principal direction (as lines), degrees; judged only where
        the truth is not umbilic within the curvature tolerance (``k1 - k2`` above the
        larger of the two curvature tolerances).
    angle_atol_deg : float
        Degrees: floor of the angle checks against the uncertainty (float64 fits of exact
        data leave errors of order 1e-6 deg with a reported uncertainty near 0).
    sigmas : float
        The stated multiple of the reported uncertainty: an error is *within the
        uncertainty* when ``error <= sigmas * std + floor``, the floor being the curvature
        floor ``k_scale_rtol max(|k1|, |k2|) + k_atol`` (1/mm) for curvatures,
        ``angle_atol_deg`` for the normal, and what the curvature floor means for a
        direction, ``degrees(k_floor / (k1 - k2))``, for d1. The floor keeps exact-data
        results (std near 0, errors ~1e-7 relative) accurate.
    patch_noise_sigmas, patch_rtol : float
        A patch is within tolerance when its mean distance to the true surface inside its
        domain is at most ``patch_noise_sigmas * noise + patch_rtol * half_length`` (between
        three curves it interpolates; the thesis's good bottle patch is 0.7 % of its radius
        off), and within its uncertainty when at most ``sigmas * data_residual + patch_rtol
        * half_length``.
    """

    k_rtol: float = 0.05
    k_atol: float = 1e-9
    k_scale_rtol: float = 1e-3
    normal_deg: float = 1.0
    d1_deg: float = 5.0
    angle_atol_deg: float = 1e-3
    sigmas: float = 3.0
    patch_noise_sigmas: float = 2.0
    patch_rtol: float = 0.01

    def describe(self) -> str:
        """The rule in one paragraph (for reports)."""
        return (
            f"An answer is accurate only when each of k1, k2, the normal and (away from umbilics) d1 is within its "
            f"tolerance AND its error is within {self.sigmas:g} times the uncertainty the result itself reports "
            f"(plus a resolution floor). Tolerances: k_i within {100 * self.k_rtol:g} % of its own |k_i| + "
            f"{self.k_scale_rtol:g} max(|k1|, |k2|) + {self.k_atol:g} 1/mm; normal within {self.normal_deg:g} deg; "
            f"d1 within {self.d1_deg:g} deg where k1 - k2 exceeds the curvature tolerance. Uncertainties: k1_std, "
            f"k2_std; for the normal the largest curve fit's tangent std; for d1 hypot(k1_std, k2_std) / (k1 - k2) "
            f"of the estimate. A patch is within tolerance at {self.patch_noise_sigmas:g} noise sigma + "
            f"{100 * self.patch_rtol:g} % of the curve half-length from the true surface inside its domain, and within "
            f"its uncertainty at {self.sigmas:g} times its data residual + the same {100 * self.patch_rtol:g} %; with "
            f"no verification point inside its domain it is not measured. Outcomes: accurate (both conditions for "
            f"every quantity); flagged (outside tolerance but within {self.sigmas:g} x the reported uncertainty: the "
            f"result warned; or only directions wrong at a point reported umbilic); overconfident (within tolerance, "
            f"but an error beyond {self.sigmas:g} x the reported uncertainty); FAILURE (outside both)."
        )


RULE = VerdictRule()


@dataclass(frozen=True)
class Check:
    """One quantity of a verdict.

    Attributes
    ----------
    quantity : str
        ``"k1"``, ``"k2"``, ``"normal"``, ``"d1"`` or ``"patch"``.
    unit : str
        ``"1/mm"``, ``"deg"`` or ``"mm"``.
    error : float
        Absolute error against the truth (angles as lines for d1), in ``unit``.
    tolerance : float
        Its tolerance, in ``unit``.
    std : float
        The uncertainty the result reports for it, in ``unit`` (inf: none it can stand by).
    bound : float
        ``sigmas * std + floor``: the largest error the reported uncertainty covers.
    within_tolerance, within_uncertainty : bool
        ``error <= tolerance`` and ``error <= bound`` (False for a non-finite error).
    warned : bool
        ``within_uncertainty``, or a direction at a point the estimate reports umbilic.
    """

    quantity: str
    unit: str
    error: float
    tolerance: float
    std: float
    bound: float
    within_tolerance: bool
    within_uncertainty: bool
    warned: bool

    def describe(self, sigmas: float, true_value: float | None = None) -> str:
        """``"k1 off by 0.00141 1/mm (37.1 % of |k1|, tolerance 0.000257, 3 std 0.000879)"``."""
        rel = f"{100 * self.error / abs(true_value):.3g} % of |{self.quantity}|, " if true_value else ""
        return (f"{self.quantity} off by {self.error:.3g} {self.unit} ({rel}tolerance {self.tolerance:.3g}, "
                f"{sigmas:g} std {sigmas * self.std:.3g})")


def _check(quantity: str, unit: str, error: float, tol: float, std: float, floor: float, sigmas: float,
           umbilic_direction: bool = False) -> Check:
    error, std = float(error), float(std)
    bound = sigmas * std + floor
    within_u = bool(np.isfinite(error) and error <= bound)
    return Check(quantity, unit, error, float(tol), std, float(bound), bool(np.isfinite(error) and error <= tol),
                 within_u, within_u or umbilic_direction)


@dataclass(frozen=True)
class Verdict:
    """The judgement of one result.

    Attributes
    ----------
    outcome : str
        One of :data:`OUTCOMES`.
    why : str
        One readable line: each offending quantity with its error, tolerance and reported
        uncertainty, or what was checked.
    checks : tuple of Check
        Per quantity (empty when nothing was measured).
    """

    outcome: str
    why: str
    checks: tuple[Check, ...] = ()

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready: ``outcome``, ``why`` and ``checks`` (a dict per quantity)."""
        return {"outcome": self.outcome, "why": self.why, "checks": {c.quantity: asdict(c) for c in self.checks}}


def _outcome(checks: Sequence[Check]) -> str:
    if any(not c.within_tolerance and not c.warned for c in checks):
        return "FAILURE"
    if any(not c.within_tolerance for c in checks):
        return "flagged"
    if any(not c.warned for c in checks):
        return "overconfident"
    return "accurate"


def _verdict(checks: list[Check], sigmas: float, truths: dict[str, float], extra: str = "") -> Verdict:
    outcome = _outcome(checks)
    bad = [c for c in checks if not (c.within_tolerance and c.warned)]
    if bad:
        parts = []
        for c in bad:
            text = c.describe(sigmas, truths.get(c.quantity))
            if not c.within_uncertainty and c.warned:
                text += ", at a point reported umbilic"
            parts.append(text)
        why = "; ".join(parts)
    else:
        worst = max(checks, key=lambda c: c.error / c.tolerance if c.tolerance > 0 else 0.0)
        why = (f"{', '.join(c.quantity for c in checks)} within tolerance and {sigmas:g} std (largest: "
               f"{worst.quantity} off by {worst.error:.2g} {worst.unit}, tolerance {worst.tolerance:.2g})")
    return Verdict(outcome, why + extra, tuple(checks))


def _angle_deg(a: Any, b: Any, line: bool = False) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    c = float(np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b)))
    c = abs(c) if line else c
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))) if np.isfinite(c) else float("nan")


def _need(d: dict[str, Any], keys: Sequence[str], what: str) -> None:
    missing = [k for k in keys if k not in d or d[k] is None]
    if missing:
        raise ValueError(f"{what} lacks {', '.join(missing)} (needs {', '.join(keys)})")


def judge_estimate(est: dict[str, Any], truth: dict[str, Any], rule: VerdictRule = RULE) -> Verdict:
    """Judge a curvature estimate against the truth with ``rule``.

    Parameters
    ----------
    est : dict
        ``k1, k2`` (1/mm), ``k1_std, k2_std`` (1/mm), ``normal`` and ``d1`` ((3,) unit
        vectors), ``umbilic`` (bool) and either ``fits`` (list of dicts with ``tangent_std``,
        rad: the normal's uncertainty is the largest, in degrees) or ``normal_std_deg``.
        The d1 uncertainty is ``degrees(hypot(k1_std, k2_std) / (k1 - k2))`` of the estimate.
        A non-finite value is a wrong answer (``"FAILURE"``), not an exception.
    truth : dict
        ``k1, k2`` (1/mm, finite), ``normal`` and ``d1`` ((3,)).
    rule : VerdictRule

    Returns
    -------
    Verdict
        ``checks`` for k1, k2, the normal and d1 (d1 only where the true ``k1 - k2`` exceeds
        the larger curvature tolerance).

    Raises
    ------
    ValueError
        A key is missing, or the truth's curvature is not finite.
    """
    _need(est, ("k1", "k2", "k1_std", "k2_std", "normal", "d1", "umbilic"), "estimate")
    _need(truth, ("k1", "k2", "normal", "d1"), "truth")
    if "normal_std_deg" in est and est["normal_std_deg"] is not None:
        normal_std = float(est["normal_std_deg"])
    elif est.get("fits"):
        normal_std = float(np.degrees(max(float(f["tangent_std"]) for f in est["fits"])))
    else:
        raise ValueError("estimate lacks fits (with tangent_std, rad) or normal_std_deg: the normal's uncertainty")
    t1, t2 = float(truth["k1"]), float(truth["k2"])
    if not (np.isfinite(t1) and np.isfinite(t2)):
        raise ValueError(f"truth curvatures must be finite, got k1 = {t1}, k2 = {t2}")
    k1, k2 = float(est["k1"]), float(est["k2"])
    s = rule.sigmas
    floor = rule.k_scale_rtol * max(abs(t1), abs(t2)) + rule.k_atol
    tols = {q: rule.k_rtol * abs(t) + floor for q, t in (("k1", t1), ("k2", t2))}
    checks = [
        _check("k1", "1/mm", abs(k1 - t1), tols["k1"], est["k1_std"], floor, s),
        _check("k2", "1/mm", abs(k2 - t2), tols["k2"], est["k2_std"], floor, s),
        _check("normal", "deg", _angle_deg(est["normal"], truth["normal"]), rule.normal_deg, normal_std,
               rule.angle_atol_deg, s),
    ]
    extra = ""
    if t1 - t2 > max(tols.values()):
        gap = k1 - k2
        std_k = float(np.hypot(est["k1_std"], est["k2_std"]))
        d1_std = float(np.degrees(std_k / gap)) if gap > 0 else float("inf")
        d1_floor = float(np.degrees(floor / gap)) if gap > 0 else float("inf")
        checks.append(_check("d1", "deg", _angle_deg(est["d1"], truth["d1"], line=True), rule.d1_deg, d1_std,
                             d1_floor, s, umbilic_direction=bool(est["umbilic"])))
    else:
        extra = "; d1 not judged (true k1 - k2 within the curvature tolerance)"
    if est["umbilic"]:
        extra += "; reported umbilic"
    return _verdict(checks, s, {"k1": t1, "k2": t2}, extra)


def judge_patch(err_truth_mm: float | None, err_data_mm: float, noise_mm: float, half_length_mm: float,
                rule: VerdictRule = RULE) -> Verdict:
    """Judge a patch by its mean distance to the true surface inside its domain.

    Parameters
    ----------
    err_truth_mm : float or None
        Mean |dz| (mm) of noise-free verification points inside the patch domain; None when
        none lies inside: the verdict is then ``"not measured"``.
    err_data_mm : float
        Mean |dz| (mm) of the data the patch was fitted to: the uncertainty it reports.
    noise_mm : float
        The data's noise sigma, mm.
    half_length_mm : float
        Half length of the data curves, mm.
    rule : VerdictRule

    Returns
    -------
    Verdict
        One check, ``"patch"`` (mm); tolerance ``patch_noise_sigmas * noise + patch_rtol *
        half_length``, bound ``sigmas * err_data + patch_rtol * half_length``.
    """
    if err_truth_mm is None:
        return Verdict("not measured", "patch not measured: no verification point inside its domain")
    rel = rule.patch_rtol * float(half_length_mm)
    c = _check("patch", "mm", err_truth_mm, rule.patch_noise_sigmas * float(noise_mm) + rel, err_data_mm, rel,
               rule.sigmas)
    outcome = _outcome([c])
    why = f"patch {c.error:.3g} mm from the surface inside its domain (tolerance {c.tolerance:.3g} mm"
    if outcome != "accurate":
        why += f"; {rule.sigmas:g} x its data residual {err_data_mm:.3g} mm + {rel:.3g} mm = {c.bound:.3g} mm"
    why += ")"
    return Verdict(outcome, why, (c,))


def worst(outcomes: Sequence[str]) -> str:
    """The worst of ``outcomes`` (each one of :data:`OUTCOMES`; raises ``ValueError`` otherwise)."""
    unknown = sorted(set(outcomes) - set(OUTCOMES))
    if unknown or not outcomes:
        raise ValueError(f"outcomes must be a non-empty list of {OUTCOMES}, got {list(outcomes)}")
    return max(outcomes, key=OUTCOMES.index)
