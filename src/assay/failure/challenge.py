"""`challenge`: a failure-mode search against a certificate's end point.

A certificate of a credibly bounded tail states a `confidence` upper limit of the fitted
distribution's end point: the level no run should exceed, if the GEV model holds beyond the
data. It is an extrapolation, and a search can refute it. `challenge` runs `falsify` on the
certified design with the end point as the threshold; a run above it refutes the end point,
and the certificate says so in its statement, its summary and its `challenge` field (a
`assay.certify.challenged.Challenge`). The worst run found is kept with its exogenous draw and
its prior density, so that it can be simulated again (`problem.simulate(design, draw)`).

A sensitivity certificate's end point bounds the slope |J(φ1) - J(φ2)| / ||φ1 - φ2|| of pairs
of runs: the search then runs over pairs, on `assay.failure.pairs.pair_problem`, whose runs are
pairs and whose metric is their slope; the worst pair's draw names each varied name twice
(`NAME/1`, `NAME/2`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from assay._types import Design, Key
from assay.certify.challenged import Challenge
from assay.certify.result import Certificate
from assay.certify.statement import statement
from assay.failure.falsify import falsify
from assay.failure.pairs import SLOPE, pair_problem
from assay.fingerprint import design_hash
from assay.problem import DesignProblem

__all__ = ["challenge"]


def challenge(
    problem: DesignProblem,
    design: Design,
    certificate: Certificate,
    *,
    key: Key,
    method: str = "mala",
    chains: int = 32,
    steps: int = 400,
    nominal: Mapping[str, Any] | None = None,
) -> Certificate:
    """Search for runs of `design` above `certificate`'s end point; the certificate with the
    outcome in its `challenge` field and its statement.

    Args:
        problem: the design problem the certificate is of.
        design: the certified design (checked against the certificate's design hash).
        certificate: a certificate that states an end point (`credibly_bounded`): of the
            metric for a worst-case certificate, of the slope for a sensitivity one.
        key: the search's key.
        method, chains, steps: the search's (`falsify`): `"mala"`, `"hmc"`, `"rmh"` or
            `"random"`.
        nominal: for a sensitivity certificate, the values of the names that are neither
            varied nor frozen, as given to `assay.sensitivity`.

    Returns:
        The certificate, with `challenge` set and, when a run above the end point was found,
        a statement that says the end point is refuted.

    Raises:
        ValueError: a certificate that states no end point, a design that is not the
            certified one, `nominal` that does not complete a sensitivity certificate's
            names, or an invalid search option.

    Example:
        >>> bounded = assay.DesignProblem(
        ...     jnp.array([1.0]), exogenous={"u": dist.Uniform(0.0, 1.0)},
        ...     simulate=lambda theta, phi: theta[0] * phi["u"], cost=lambda x: x)
        >>> found = assay.certify(bounded, bounded.design, key=jax.random.key(0), blocks=50,
        ...                       block_size=20, holdout=10)
        >>> found.credibly_bounded, found.endpoint_bound >= 1.0  # the true end point is 1
        (True, True)
        >>> checked = assay.challenge(bounded, bounded.design, found, key=jax.random.key(1),
        ...                           chains=8, steps=100)
        >>> checked.challenge.refuted  # no run is above 1
        False
    """
    if not certificate.credibly_bounded or certificate.endpoint_bound is None:
        raise ValueError(
            "the certificate states no end point (its fitted tail is not credibly bounded, "
            f"P(xi<0)={certificate.prob_bounded}), so there is nothing to challenge; its bound "
            "is a quantile of the block maximum, which single runs exceed by design"
        )
    certified = certificate.provenance.get("design_hash")
    if certified is not None and certified != design_hash(problem, design):
        raise ValueError(
            "the design is not the certified one (its hash differs from the certificate's "
            "design_hash); pass the design the certificate was made for"
        )
    threshold = float(certificate.endpoint_bound)
    searched, metric = problem, certificate.metric
    if certificate.kind == "sensitivity":
        searched = pair_problem(problem, certificate.metric, certificate.vary, nominal)
        metric = SLOPE
    found = falsify(
        searched,
        design,
        key=key,
        metric=metric,
        threshold=threshold,
        method=method,
        chains=chains,
        steps=steps,
    )
    worst = int(np.argmax(found.values)) if found.failures else None
    record = Challenge(
        threshold=threshold,
        method=found.method,
        chains=found.chains,
        steps=found.steps,
        simulations=found.simulations,
        found=found.failures,
        refuted=found.failures > 0,
        worst=math.nan if worst is None else float(found.values[worst]),
        worst_log_prior=math.nan if worst is None else float(found.log_prior[worst]),
        worst_draw={} if worst is None else {k: v[worst] for k, v in found.exogenous.items()},
    )
    challenged = dataclasses.replace(certificate, challenge=record)
    return dataclasses.replace(challenged, statement=statement(challenged))
