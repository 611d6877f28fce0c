"""The Bayesian GEV fit (`Bayes`): NumPyro NUTS on the standardized maxima, and its checks.

NumPyro is imported when a fit runs, not with this module.
"""

from __future__ import annotations

import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from assay._types import Key
from assay.certify.fit_methods import Bayes
from assay.certify.gev_distribution import gev_logpdf
from assay.certify.gev_fit import GEVFit
from assay.certify.gev_likelihood import _nll_jit, _nll_natural, _padded, _standardize
from assay.certify.gev_mle import _mle_standardized


def _gev_model(z: Array) -> None:
    """NumPyro model on standardized maxima (mean 0, sd 1)."""
    import numpyro
    import numpyro.distributions as dist

    mu = numpyro.sample("mu", dist.Normal(0.0, 10.0))
    log_sigma = numpyro.sample("log_sigma", dist.Normal(0.0, 2.0))
    xi = numpyro.sample("xi", dist.Normal(0.0, 0.5))
    numpyro.factor("loglik", jnp.sum(gev_logpdf(z, mu, jnp.exp(log_sigma), xi)))


def _chain_method(chains: int) -> str:
    """Parallel when there is a device per chain, else vectorized (sequential chains repeat the
    XLA compilation that dominates a fit's time: docs/performance.md)."""
    return "parallel" if len(jax.devices()) >= chains else "vectorized"


def _fit_bayes(x: np.ndarray, key: Key, method: Bayes) -> GEVFit:
    """The posterior of the maxima `x` (validated by `fit_gev`) by NUTS with `method`'s options."""
    from numpyro.diagnostics import effective_sample_size, split_gelman_rubin
    from numpyro.infer import MCMC, NUTS

    chains, warmup, draws = method.chains, method.warmup, method.draws
    loc, scale = _standardize(x)
    z = (x - loc) / scale
    with jax.enable_x64(True):
        theta, _, _ = _mle_standardized(z)
        zj = jnp.asarray(z)
        k_init, k_run = jax.random.split(key)
        jitter = 0.05 * np.asarray(jax.random.normal(k_init, (chains, 3), dtype=jnp.float64))
        inits = theta[None, :] + jitter
        zw = _padded(z)
        feasible = np.array([math.isfinite(float(_nll_jit(jnp.asarray(t), zw))) for t in inits])
        inits[~feasible] = theta
        # NumPyro takes one chain's start unbatched: a (1,)-shaped start would make each
        # parameter a vector of length 1.
        starts = inits if chains > 1 else inits[0]
        init_params = {
            "mu": jnp.asarray(starts[..., 0]),
            "log_sigma": jnp.asarray(starts[..., 1]),
            "xi": jnp.asarray(starts[..., 2]),
        }
        mcmc = MCMC(
            NUTS(_gev_model, target_accept_prob=method.target_accept),
            num_warmup=warmup,
            num_samples=draws,
            num_chains=chains,
            chain_method=_chain_method(chains),
            progress_bar=False,
        )
        mcmc.run(k_run, zj, init_params=init_params, extra_fields=("diverging",))
        by_chain = {k: np.asarray(v) for k, v in mcmc.get_samples(group_by_chain=True).items()}
        diverging = np.asarray(mcmc.get_extra_fields()["diverging"])
    post = {
        "mu": loc + scale * by_chain["mu"],
        "sigma": scale * np.exp(by_chain["log_sigma"]),
        "xi": by_chain["xi"],
    }
    rhat = {k: float(split_gelman_rubin(v)) for k, v in post.items()}
    ess = {k: float(effective_sample_size(v)) for k, v in post.items()}
    n_div = int(diverging.sum())
    total = int(diverging.size)
    flat = {k: v.reshape(-1) for k, v in post.items()}
    max_rhat = max(rhat.values())
    min_ess = min(ess.values())
    warnings: list[str] = []
    if not (max_rhat <= 1.01):
        warnings.append(
            f"The chains disagree (largest R-hat {max_rhat:.3f} > 1.01): the posterior is not "
            "reliably explored; increase warmup and draws."
        )
    if n_div > 0.01 * total:
        warnings.append(
            f"{n_div} of {total} draws ({100 * n_div / total:.1f}%) were divergent transitions "
            "(more than 1%): the sampler could not follow the posterior; results may be biased."
        )
    if not (min_ess >= 100 * chains):
        warnings.append(
            f"Only {min_ess:.0f} effective draws for some parameter (want at least "
            f"{100 * chains}); tail quantiles of the posterior are imprecise."
        )
    mu, sigma, xi = (float(np.median(flat[k])) for k in ("mu", "sigma", "xi"))
    with jax.enable_x64(True):
        nll = float(_nll_natural(jnp.asarray([mu, sigma, xi]), _padded(x)))
    cov = np.cov(np.stack([flat["mu"], flat["sigma"], flat["xi"]]))
    diagnostics: dict[str, Any] = {
        "chains": chains,
        "warmup": warmup,
        "draws": draws,
        "target_accept": method.target_accept,
        "chain_method": _chain_method(chains),
        "r_hat": rhat,
        "r_hat_max": max_rhat,
        "ess": ess,
        "ess_min": min_ess,
        "divergences": n_div,
        "divergence_fraction": n_div / total,
        "prior": "standardized data: mu~N(0,10), log sigma~N(0,2), xi~N(0,0.5)",
    }
    return GEVFit(
        method=Bayes.name,
        mu=mu,
        sigma=sigma,
        xi=xi,
        se_mu=float(np.std(flat["mu"], ddof=1)),
        se_sigma=float(np.std(flat["sigma"], ddof=1)),
        se_xi=float(np.std(flat["xi"], ddof=1)),
        nll=nll,
        n=int(x.size),
        data=x,
        samples=flat,
        cov=cov,
        diagnostics=diagnostics,
        warnings=tuple(warnings),
    )
