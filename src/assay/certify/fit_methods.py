"""How a GEV is fitted, as a value: `MLE()` or `Bayes(chains=4, warmup=1000, draws=2000)`.

`fit_gev`, `assay.certify`, `assay.sensitivity` and `coverage_study` take a method value or its
name (`"mle"`, `"bayes"`: that method with its defaults); `choose_fit_method` is the one place
that turns what they were given into a value, and the command line's `--fit` / `--method`
strings are the names in `FIT_METHODS`. Whether a method draws random numbers, and so needs a
key, is its `needs_key`.
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

__all__ = ["FIT_METHODS", "MLE", "Bayes", "FitMethod", "choose_fit_method"]


@dataclasses.dataclass(frozen=True)
class MLE:
    """Maximum likelihood: L-BFGS-B on (mu, log sigma, xi) of the standardized maxima.

    Started from Hosking's probability-weighted-moment estimates with Gumbel fall-back starts,
    the shape searched in [-1, 2]; standard errors from the inverse Hessian in (mu, sigma, xi),
    bounds from the profile likelihood. Deterministic: it takes no key.

    Attributes:
        name: the method's name, `"mle"`.
        needs_key: False.

    Example:
        >>> MLE().name, MLE().needs_key, MLE().settings()
        ('mle', False, {})
    """

    name: ClassVar[str] = "mle"
    needs_key: ClassVar[bool] = False

    def settings(self) -> dict[str, Any]:
        """The method's options by name (none), as a certificate's provenance records them."""
        return {}


@dataclasses.dataclass(frozen=True, kw_only=True)
class Bayes:
    """A Bayesian posterior by NumPyro's NUTS, on the standardized maxima ``(x - mean) / sd``.

    Weakly informative priors mu_z ~ N(0, 10), log sigma_z ~ N(0, 2), xi ~ N(0, 0.5) (in data
    units mu ~ N(mean, 10 sd), log sigma ~ N(log sd, 2)); chains start near the maximum-likelihood
    estimate. Point estimates are posterior medians; the fit warns for R-hat > 1.01, more than 1%
    divergent transitions or fewer than 100 effective draws per chain. It draws random numbers,
    so a fit needs a key (`needs_key`).

    Attributes:
        chains: NUTS chains, run in parallel when there is a device per chain, else vectorized.
        warmup: warm-up iterations per chain.
        draws: draws kept per chain (at least 2).
        target_accept: NUTS's target acceptance probability, in (0, 1). Smaller steps keep
            trajectories off the edge of the support: at NumPyro's default 0.8, 1-2% of Port
            Pirie's transitions diverged there, at 0.95 about 0.3%.
        name: the method's name, `"bayes"`.
        needs_key: True.

    Raises:
        ValueError: an option out of range.

    Example:
        >>> method = Bayes(chains=2, draws=500)
        >>> method
        Bayes(chains=2, warmup=1000, draws=500, target_accept=0.95)
        >>> method.needs_key, method.settings()["draws"]
        (True, 500)
    """

    chains: int = 4
    warmup: int = 1000
    draws: int = 2000
    target_accept: float = 0.95
    name: ClassVar[str] = "bayes"
    needs_key: ClassVar[bool] = True

    def __post_init__(self) -> None:
        for option, value, least in (
            ("chains", self.chains, 1),
            ("warmup", self.warmup, 1),
            ("draws", self.draws, 2),
        ):
            if isinstance(value, bool) or not isinstance(value, int) or value < least:
                raise ValueError(f"{option} must be an integer >= {least}, got {value!r}")
        accept = self.target_accept
        if isinstance(accept, bool) or not isinstance(accept, int | float) or not 0 < accept < 1:
            raise ValueError(f"target_accept must be a number in (0, 1), got {accept!r}")

    def settings(self) -> dict[str, Any]:
        """The method's options by name, as a certificate's provenance records them."""
        return dataclasses.asdict(self)


FitMethod = MLE | Bayes
"""A GEV fitting method value."""

_KINDS: tuple[type[MLE] | type[Bayes], ...] = (MLE, Bayes)

FIT_METHODS: tuple[str, ...] = tuple(kind.name for kind in _KINDS)
"""The names of the fitting methods: `("mle", "bayes")`."""


def choose_fit_method(method: str | FitMethod, **options: Any) -> FitMethod:
    """The fitting method value to run: `method` itself, or the method it names with `options`.

    Args:
        method: a method value (`Bayes(chains=2)`), or a name from `FIT_METHODS` for that
            method with its defaults.
        **options: options of the named method by name (`None`: not given), e.g. the `chains`,
            `warmup` and `draws` of `fit_gev`: `choose_fit_method("bayes", draws=500)` is
            `Bayes(draws=500)`.

    Returns:
        An `MLE` or a `Bayes`.

    Raises:
        ValueError: an unknown name; an option the method does not take; an option given
            beside a method value, which holds its own; or an option's value out of range.

    Example:
        >>> choose_fit_method("bayes", chains=2, warmup=None)
        Bayes(chains=2, warmup=1000, draws=2000, target_accept=0.95)
        >>> try:
        ...     choose_fit_method("mle", draws=500)
        ... except ValueError as error:
        ...     print(error)
        draws is an option of Bayes, not of 'mle'; pass method=Bayes(draws=500), or leave draws out
    """
    given = {name: value for name, value in options.items() if value is not None}
    if isinstance(method, MLE | Bayes):
        for name, value in given.items():
            if name not in _fields(type(method)):
                _refuse(name, value, repr(method))
            raise ValueError(
                f"{name}={value!r} was given beside method={method!r}, which holds its own "
                f"options; pass method={dataclasses.replace(method, **{name: value})!r} instead"
            )
        return method
    if isinstance(method, type) and method in _KINDS:
        raise ValueError(
            f"method must be a method value, got the class {method.__name__}: "
            f"pass method={method.__name__}()"
        )
    kinds = {kind.name: kind for kind in _KINDS}
    if not isinstance(method, str) or method not in kinds:
        raise ValueError(
            f"method must be 'mle' or 'bayes', or a method value (assay.MLE(), "
            f"assay.Bayes(chains=..., warmup=..., draws=...)), got {method!r}"
        )
    kind = kinds[method]
    for name, value in given.items():
        if name not in _fields(kind):
            _refuse(name, value, repr(method))
    return kind(**given)


def _fields(kind: type[MLE] | type[Bayes]) -> tuple[str, ...]:
    """The options a method takes: its dataclass fields."""
    return tuple(field.name for field in dataclasses.fields(kind))


def _refuse(name: str, value: Any, method: str) -> None:
    """Raise for the option `name`, which `method` (a name or a value's repr) does not take."""
    takers = [kind.__name__ for kind in _KINDS if name in _fields(kind)]
    if not takers:
        known = sorted({option for kind in _KINDS for option in _fields(kind)})
        raise ValueError(f"{name} is not an option of any fit method; the options are {known}")
    raise ValueError(
        f"{name} is an option of {takers[0]}, not of {method}; pass "
        f"method={takers[0]}({name}={value!r}), or leave {name} out"
    )
