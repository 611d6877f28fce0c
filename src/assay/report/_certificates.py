"""The certificates' part of the report page: per certificate its statement, fit, bounds,
figures, worst runs, fit diagnostics and soundness tests.
"""

from __future__ import annotations

from typing import Any

from assay.report._markup import _e, _figure, _figure_png, _note, _num, _pairs, _Raw, _table
from assay.report._run_directory import _Run
from assay.report._worst_runs import _worst_runs


def _certificates_section(run: _Run) -> str:
    if not run.certificates:
        return _note("No certificate-*.json in this run directory.")
    return "\n".join(
        _certificate_block(run, label, certificate)
        for label, certificate in run.certificates.items()
    )


def _certificate_block(run: _Run, label: str, certificate: Any) -> str:
    parts = [f'<article class="certificate" id="certificate-{_e(label)}">']
    parts.append(f"<h3>{_e(label)} ({_e(certificate.kind)}, metric {_e(certificate.metric)})</h3>")
    parts.append(f'<p class="statement">{_e(certificate.statement)}</p>')
    rows: list[tuple[str, Any]] = []  # the heading gives the kind and the metric
    if certificate.vary is not None:
        rows.append(("varied exogenous names", ", ".join(certificate.vary)))
    rows += [
        ("fitted blocks × block size", f"{certificate.blocks:,} × {certificate.block_size:,}"),
        ("held-out blocks", certificate.holdout),
        ("simulations", certificate.simulations),
        ("failed simulations", certificate.failures),
        ("content", certificate.content),
        ("confidence", certificate.confidence),
    ]
    fit = certificate.fit
    if fit is not None:
        rows += [
            (f"GEV fit ({fit.method}): μ", f"{_num(fit.mu)} (se {_num(fit.se_mu)})"),
            ("σ", f"{_num(fit.sigma)} (se {_num(fit.se_sigma)})"),
            ("ξ", f"{_num(fit.xi)} (se {_num(fit.se_xi)})"),
            ("P(ξ < 0)", certificate.prob_bounded),
        ]
    parts.append(_pairs(rows))
    parts.append(_table(["bound", "value", "what the number is"], _bound_rows(certificate)))
    if certificate.exceedances is not None:
        sentence = certificate.exceedances.sentence(certificate.units)
        parts.append(_pairs([("runs above the threshold", sentence)]))
    if certificate.challenge is not None:
        sentence = certificate.challenge.sentence(certificate.units)
        parts.append(_pairs([("end point challenged", sentence)]))
    parts.append(
        '<div class="gallery">'
        + _figure(_certificate_png(certificate), f"CDF of the {label} block maxima")
        + _figure(
            _histogram_png(certificate),
            f"histogram of the {label} block maxima, with the fitted GEV density and the "
            "stated bound",
        )
        + "</div>"
    )
    parts.extend(_worst_runs(run, label, certificate))
    parts.append("<h4>Fit diagnostics</h4>")
    if fit is None:
        parts.append(_note("No GEV was fitted (failed simulations make every bound infinite)."))
    else:
        if fit.warnings:
            parts.append(
                '<ul class="warnings">'
                + "".join(f"<li>{_e(w)}</li>" for w in fit.warnings)
                + "</ul>"
            )
        else:
            parts.append("<p>The fit raised no warnings.</p>")
        if fit.diagnostics:
            parts.append(_pairs(sorted(fit.diagnostics.items())))
        parts.extend(_checks(certificate))
    parts.append("<h4>Soundness on held-out blocks</h4>")
    soundness = certificate.soundness
    if soundness is None:
        parts.append(_note("No held-out blocks, so no KS soundness tests."))
    else:
        rows_ks = [
            (
                row.name,
                row.null_hypothesis,
                row.statistic,
                row.p_value,
                _Raw(
                    f'<span class="{"rejected" if row.rejected else "kept"}">'
                    f"{'rejected' if row.rejected else 'not rejected'}</span>"
                ),
                row.conclusion,
            )
            for row in soundness.rows
        ]
        parts.append(
            _table(
                ["test", "null hypothesis", "KS statistic", "p-value", "H0", "conclusion"],
                rows_ks,
                caption=(
                    f"One-sided KS tests on {soundness.n_holdout} held-out block maxima at "
                    f"α = {_num(soundness.alpha)}; a rejection is evidence of a problem."
                ),
            )
        )
    parts.append("</article>")
    return "\n".join(parts)


def _checks(certificate: Any) -> list[str]:
    """The GEV diagnostic plots, the Anderson-Darling and block-size checks, and the
    threshold model, from the certificate's `diagnostics` data."""
    from assay.certify.diagnostics import ADTest, GEVDiagnostics, Stability
    from assay.certify.pot import POTFit
    from assay.report.diagnostic_figures import plot_diagnostics
    from assay.report.pot_figures import plot_pot_tail, plot_threshold_stability

    checks = certificate.diagnostics or {}
    parts = []
    gev = checks.get("gev")
    if gev and "error" not in gev:
        diagnostics = GEVDiagnostics.from_dict(gev)
        parts.append(
            _figure(
                _figure_png(plot_diagnostics(diagnostics)),
                "GEV diagnostics: probability, quantile and return-level plots with simulated "
                f"{_num(100 * diagnostics.band)}% bands, and the profile likelihood of the bound",
            )
        )
    rows: list[tuple[str, Any]] = []
    if "anderson_darling" in checks:
        test = ADTest.from_dict(checks["anderson_darling"])
        rows.append(("Anderson-Darling on held-out blocks", test.conclusion))
    if "block_size_stability" in checks:
        stability = Stability.from_dict(checks["block_size_stability"])
        rows.append(
            (
                "block-size stability (pairs of blocks merged)",
                "stable" if stability.stable else " ".join(stability.warnings),
            )
        )
    pot = checks.get("pot")
    if pot and "error" not in pot:
        fit = POTFit.from_dict(pot["fit"])
        rows.append(  # its bound is the table's pot rule row
            (
                "threshold model",
                f"{fit.exceedances:,} runs above u = {_num(fit.threshold)}; GPD ξ = "
                f"{_num(fit.xi)}; its bound is the pot rule's, by {pot['bound']['method']}",
            )
        )
        parts.append(
            '<div class="gallery">'
            + _figure(_figure_png(plot_threshold_stability(fit)), "threshold stability")
            + _figure(_figure_png(plot_pot_tail(fit)), "exceedances against the fitted GPD")
            + "</div>"
        )
    elif pot:
        rows.append(("threshold model", pot["error"]))
    if rows:
        parts.insert(0, _pairs(rows))
    return parts


def _bound_rows(certificate: Any) -> list[tuple[str, Any, str]]:
    """`Certificate.bound_rows()` (each rule's number with the registry's line saying what it
    is); the stated rule's line also says which number it stated here and why."""
    from assay.certify.rules import STATED_RULE

    rows = []
    stated = f"bound, {STATED_RULE} rule (stated)"
    for name, value, meaning in certificate.bound_rows():
        if name == stated and certificate.stated is not None:
            meaning = f"{meaning}. Here: {certificate.stated.reason}"
        rows.append((name, value, meaning))
    return rows


def _certificate_png(certificate: Any) -> bytes:
    from assay.report.figures import plot_certificate_cdf

    return _figure_png(plot_certificate_cdf(certificate))


def _histogram_png(certificate: Any) -> bytes:
    from assay.report.figures import plot_certificate_histogram

    return _figure_png(plot_certificate_histogram(certificate))
