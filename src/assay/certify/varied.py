"""Which exogenous names a sensitivity certificate varies, and the norm its slopes then take.

A sensitivity certificate bounds slopes |ΔJ| / ||Δφ||, the norm Euclidean over the varied
names' entries as they are, unweighted. `varied_names` chooses the names as `assay sensitivity`
does (given names, else the case's study, else every name that is not frozen) and says which
norm that is, refusing the unweighted norm over every name when their scales differ too much.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from assay.cases import SensitivityStudy
    from assay.problem import DesignProblem

__all__ = ["SCALE_RATIO_LIMIT", "VariedNames", "name_scales", "varied_names"]

SCALE_RATIO_LIMIT = 10.0
"""How much the scales of the names varied by default may differ.

The slope |ΔJ| / ||Δφ|| takes the Euclidean norm over the varied names' entries as they are,
unweighted. For a random pair the distance is then mostly the widest names' change: a metric
that moves with a name r times narrower than the widest shows in the slopes of typical pairs
about r times smaller than in its own units, and the constant certified mixes units at that
ratio. Within a factor of 10 every name counts within an order of magnitude of its own scale;
beyond it the names to vary must be chosen (given, or a case's sensitivity study)."""


@dataclasses.dataclass(frozen=True)
class VariedNames:
    """The names a sensitivity certificate varies, and what its slopes' norm is.

    Attributes:
        vary: the names to vary, as chosen (`None`: every name that is not frozen, for
            `assay.sensitivity`'s `vary=None`).
        nominal: the values at which the names that do not vary are held (the case's study's),
            or `None`.
        norm: the norm in words, with each name's scale, for the certificate's provenance.
        caution: where the chosen names' scales differ by more than `SCALE_RATIO_LIMIT`, what
            that means for the slopes; else `None`.
    """

    vary: list[str] | None
    nominal: Mapping[str, Any] | None
    norm: str
    caution: str | None


def name_scales(problem: DesignProblem, names: Sequence[str]) -> dict[str, float]:
    """Each exogenous name's scale: the root mean square of its entries' standard deviations
    (NaN where the distribution has no finite one).

    Example:
        >>> from assay.cases import load_problem
        >>> name_scales(load_problem("toy"), ["initial_state", "noise"])
        {'initial_state': 0.1, 'noise': 1.0}
    """
    scales = {}
    for name in names:
        try:
            variance = np.asarray(problem.exogenous[name].variance, dtype=np.float64)
        except (AttributeError, NotImplementedError):
            variance = np.array(np.nan)
        scales[name] = float(np.sqrt(np.mean(variance)))
    return scales


def varied_names(
    problem: DesignProblem,
    vary: str | Sequence[str] | None = None,
    study: SensitivityStudy | None = None,
) -> VariedNames:
    """The names a sensitivity certificate of `problem` varies, and the norm of its slopes.

    `vary` names them, else the case's `study`, else every name that is not frozen; the last
    is refused when the names' scales (`name_scales`) differ by more than `SCALE_RATIO_LIMIT`
    or one of them has no finite standard deviation, since the unweighted norm would then
    mostly measure the widest names. Chosen names may differ more; the result says so in
    `caution`.

    Args:
        problem: the problem certified.
        vary: exogenous names, or one text of comma-separated names (`--vary`); `None` leaves
            the choice to `study`.
        study: the case's sensitivity study (`Case.sensitivity`), or `None`.

    Raises:
        assay.pipeline.SettingError: `vary` names no name, or one that is not exogenous.
        ValueError: neither `vary` nor `study` is given and every name's scales differ too
            much; the message lists the scales and how to choose.

    Example:
        >>> from assay.cases import load_problem
        >>> chosen = varied_names(load_problem("toy"), "noise")
        >>> chosen.vary, chosen.norm
        (['noise'], 'Euclidean over the entries of noise, unweighted (scales: noise 1)')
    """
    nominal = study.nominal if study is not None else None
    if vary is not None:
        given = vary if isinstance(vary, str) else ",".join(vary)
        names_given = vary.split(",") if isinstance(vary, str) else list(vary)
        chosen_names = [name.strip() for name in names_given if name.strip()]
        unknown = sorted(set(chosen_names) - set(problem.exogenous))
        if unknown or not chosen_names:
            from assay.pipeline import SettingError

            raise SettingError(
                "vary",
                given,
                f"comma-separated exogenous names of {problem.name}: {sorted(problem.exogenous)}",
                f"unknown: {unknown}" if unknown else "no name given",
            )
        varied: list[str] | None = chosen_names
        names, chosen = sorted(set(chosen_names)), "--vary"
    elif study is not None:
        varied = list(study.vary)
        names, chosen = sorted(set(varied)), "the case's sensitivity study"
    else:
        varied, names, chosen = None, list(problem.varying), ""
    scales = name_scales(problem, names)
    shown = ", ".join(f"{name} {scale:.3g}" for name, scale in scales.items())
    finite = [scale for scale in scales.values() if math.isfinite(scale) and scale > 0]
    ratio = max(finite) / min(finite) if len(finite) == len(scales) else math.inf
    # float32 parameters (0.1 held as 0.100000001) must not decide a ratio at the limit
    mixed = ratio > SCALE_RATIO_LIMIT * (1 + 1e-6)
    if mixed and not chosen:
        differ = (
            f"their scales (standard deviations) differ by {ratio:.3g}x, more than "
            f"{SCALE_RATIO_LIMIT:g}x"
            if math.isfinite(ratio)
            else "the scale of one of them is unknown (no finite standard deviation)"
        )
        raise ValueError(
            f"without --vary every exogenous name of {problem.name} varies and the slopes "
            f"take the unweighted Euclidean norm over all of them, but {differ} ({shown}); "
            f"choose the names with --vary (all of them, --vary {','.join(names)}, accepts "
            "the unweighted norm)"
        )
    norm = f"Euclidean over the entries of {', '.join(names)}, unweighted (scales: {shown})"
    caution = (
        f"the scales differ by {ratio:.3g}x (names chosen by {chosen}), so a change of the "
        "widest names weighs most"
        if mixed
        else None
    )
    return VariedNames(vary=varied, nominal=nominal, norm=norm, caution=caution)
