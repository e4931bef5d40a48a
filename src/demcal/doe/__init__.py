"""demcal.doe -- designed experiments as the seed paper uses them (sections 3.1-3.4).

Designs (rows in standard order; ``seed`` gives a seeded random run order)::

    Factor(name, low, high, code=None)          # actual units; low = coded -1, high = +1
    plackett_burman(factors, n_runs=None, seed=None) -> Design   # dummy columns D1.. kept
    box_behnken(factors, n_center=5, seed=None) -> Design        # 3 factors: 17 runs (Table 9)
    central_composite(factors, alpha="rotatable", n_center=None, seed=None) -> Design
    steepest_ascent(factors, effects, steps=None, start=None, n_runs=5, hold=()) -> Design
    Design: .factors .coded (n,k) .actual (n,k) .run_order .dummy_coded .dummy_names
            .to_rows() .to_csv(path, response_column=None) .run_sequence()

Analysis::

    analyze_screening(design | coded, response, factor_names=None) -> ScreeningResult
        .rows (factor, effect, coefficient, sum_sq, contribution_pct, f, p), .model_f, .model_p,
        .r2, .ranking(), .significant(alpha=0.05), .summary(), .to_dict()
    fit_response_surface(coded, response, factor_names, model="quadratic", factors=None)
        -> ResponseSurface: .coefficients (dict, coded), .anova (AnovaRow: source, sum_sq, df,
        mean_sq, f, p), .r2 .adj_r2 .pred_r2 .cv_percent .adeq_precision .press, .predict(coded),
        .predict_actual(actual), .prediction_interval(coded), .actual_coefficients(),
        .equation(actual=False), .summary(), .to_dict()
    relative_error_percent(simulated, physical)          # Eq. 5
    optimize_to_target(surface, target, factors=None, n_starts=40, seed=0) -> OptimumResult
        .coded .actual .predicted .desirability .prediction_interval .solutions
        .factor_ranges_coded/.factor_ranges_actual .description .summary()
    verify_against_target(values, target=None, physical_replicates=None, alpha=0.05)
        -> VerificationResult: .mean .sd .relative_error_percent .reported_relative_error_percent
        .t .df .p .welch_t .welch_df .welch_p .warning .summary()
    equivalence_test(values, target, margin, alpha=0.05) -> EquivalenceResult   # TOST
        .mean .sd .t_lower .p_lower .t_upper .p_upper .p .ci_tost (1 - 2 alpha) .ci95
        .equivalent .non_equivalent .decision ("equivalent" | "not equivalent" | "undecided") .warning
    equivalence_runs_needed(sd, margin, bias=0.0, alpha=0.05, power=0.8) -> int
    VerificationWarning: identical verification values (sd 0) and other legal-but-empty cases

Tables: ``read_table(path)`` reads a CSV (``#`` comment lines, an optional ``# bounds:``
line) and ``table_design(table, factors, levels="auto", bounds=None)`` turns named
columns into coded levels and Factor objects.
"""

from demcal._lazy import lazy_exports

_WHERE = {
    "Design": "designs", "box_behnken": "designs", "central_composite": "designs",
    "plackett_burman": "designs", "steepest_ascent": "designs",
    "Factor": "factors", "actual_to_coded": "factors", "coded_to_actual": "factors",
    "OptimumResult": "optimize", "Solution": "optimize", "optimize_to_target": "optimize",
    "target_desirability": "optimize",
    "ScreeningResult": "screening", "ScreeningRow": "screening", "analyze_screening": "screening",
    "AnovaRow": "surface", "ResponseSurface": "surface", "fit_response_surface": "surface",
    "model_terms": "surface",
    "Table": "table", "TableDesign": "table", "read_table": "table", "table_design": "table",
    "VerificationResult": "verify", "relative_error_percent": "verify",
    "verify_against_target": "verify", "EquivalenceResult": "verify", "equivalence_test": "verify",
    "equivalence_runs_needed": "verify", "VerificationWarning": "verify",
}
__all__, __getattr__, __dir__ = lazy_exports(__name__, _WHERE)
