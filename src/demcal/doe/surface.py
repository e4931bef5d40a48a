"""Response-surface models (linear, two-factor interaction, quadratic) in coded units,
with the analysis of variance as Design-Expert prints it.

Definitions (Design-Expert / Myers & Montgomery, *Response Surface Methodology*):

- term sums of squares are Type III (partial): the rise in residual SS when that one
  term is dropped, ``SS_j = b_j^2 / [(X'X)^-1]_jj``;
- Model SS = corrected total SS - residual SS, model F = (SS_model / df_model) / MSE;
- lack of fit vs pure error: pure error from runs repeated at identical settings;
- R2 = 1 - SS_res/SS_tot, adjusted R2 = 1 - (SS_res/df_res)/(SS_tot/(n-1)),
  predicted R2 = 1 - PRESS/SS_tot with PRESS = sum (e_i / (1 - h_ii))^2;
- C.V.% = 100 sqrt(MSE) / mean(y);
- Adeq Precision = (max yhat - min yhat) / sqrt(mean V(yhat)), mean V(yhat) = p MSE / n
  over the design points (a signal-to-noise ratio; > 4 is desirable).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from itertools import combinations

import numpy as np
from scipy import stats

from demcal.doe.factors import Factor
from demcal.errors import DemcalError

MODELS = ("linear", "2fi", "quadratic")
# Squares of |y| above ~1e154 overflow float64; keep a margin for sums over runs and X'X products.
MAX_ABS_RESPONSE = 1e100


def model_terms(k: int, model: str) -> np.ndarray:
    """(p, k) exponents of each model term, Design-Expert order: intercept, main effects,
    two-factor interactions, squares."""
    if model not in MODELS:
        raise DemcalError(f"unknown model {model!r}; use one of {', '.join(MODELS)}", field="model")
    rows = [np.zeros(k, dtype=int)]
    rows += [np.eye(k, dtype=int)[j] for j in range(k)]
    if model in ("2fi", "quadratic"):
        for i, j in combinations(range(k), 2):
            e = np.zeros(k, dtype=int)
            e[i] = e[j] = 1
            rows.append(e)
    if model == "quadratic":
        rows += [2 * np.eye(k, dtype=int)[j] for j in range(k)]
    return np.array(rows)


def term_name(powers, names) -> str:
    """``Intercept``, ``X2``, ``X2*X3`` or ``X2^2`` for one exponent row."""
    parts = []
    for p, n in zip(powers, names):
        if p == 1:
            parts.append(n)
        elif p >= 2:
            parts.append(f"{n}^{int(p)}")
    return "*".join(parts) if parts else "Intercept"


def model_matrix(coded: np.ndarray, powers: np.ndarray) -> np.ndarray:
    """(n, p) model matrix: each column the product of coded levels raised to the term's powers."""
    coded = np.atleast_2d(np.asarray(coded, dtype=float))
    return np.prod(coded[:, None, :] ** powers[None, :, :], axis=2)


@dataclass(frozen=True)
class AnovaRow:
    """One line of the ANOVA table; ``f`` and ``p`` are NaN where the table leaves them blank."""

    source: str
    sum_sq: float
    df: int
    mean_sq: float
    f: float = float("nan")
    p: float = float("nan")

    def to_dict(self) -> dict:
        clean = lambda v: None if v is None or not np.isfinite(v) else float(v)  # noqa: E731
        return {"source": self.source, "sum_sq": clean(self.sum_sq), "df": int(self.df),
                "mean_sq": clean(self.mean_sq), "f": clean(self.f), "p": clean(self.p)}


def _replicate_groups(coded: np.ndarray) -> np.ndarray:
    """Group index of each run; runs at identical settings share a group."""
    _, inverse = np.unique(np.round(coded, 9), axis=0, return_inverse=True)
    return inverse.ravel()


def _first_aliased_term(X: np.ndarray, names) -> str:
    for j in range(1, X.shape[1] + 1):
        if np.linalg.matrix_rank(X[:, :j]) < j:
            return names[j - 1]
    return names[-1]


@dataclass(frozen=True)
class ResponseSurface:
    """A fitted polynomial in coded units; numbers are attributes, ``summary()`` prints them."""

    factor_names: tuple[str, ...]
    model: str
    terms: tuple[str, ...]
    powers: np.ndarray
    coefficient_values: np.ndarray
    std_errors: np.ndarray
    vif: np.ndarray
    anova: tuple[AnovaRow, ...]
    r2: float
    adj_r2: float
    pred_r2: float
    cv_percent: float
    adeq_precision: float
    std_dev: float
    mean: float
    press: float
    residual_df: int
    mse: float
    xtx_inv: np.ndarray
    coded: np.ndarray
    response: np.ndarray
    fitted: np.ndarray
    factors: tuple[Factor, ...] | None = None
    notes: tuple[str, ...] = field(default=())

    @property
    def coefficients(self) -> dict[str, float]:
        """Coded-unit coefficients by term name (``Intercept``, ``X2``, ``X2*X3``, ``X2^2``)."""
        return {t: float(b) for t, b in zip(self.terms, self.coefficient_values)}

    def anova_row(self, source: str) -> AnovaRow:
        for r in self.anova:
            if r.source == source:
                return r
        raise KeyError(source)

    @property
    def model_f(self) -> float:
        return self.anova_row("Model").f

    @property
    def model_p(self) -> float:
        return self.anova_row("Model").p

    def _x(self, coded) -> np.ndarray:
        coded = np.atleast_2d(np.asarray(coded, dtype=float))
        if coded.shape[1] != len(self.factor_names):
            raise DemcalError(f"needs {len(self.factor_names)} coded levels per point, got {coded.shape[1]}",
                              field="coded")
        return model_matrix(coded, self.powers)

    def predict(self, coded) -> np.ndarray:
        """Predicted response at coded point(s) (n, k) -> (n,)."""
        return self._x(coded) @ self.coefficient_values

    def predict_actual(self, actual) -> np.ndarray:
        """Predicted response at actual-unit point(s); needs the model's ``factors``."""
        return self.predict(self.to_coded(actual))

    def to_coded(self, actual) -> np.ndarray:
        if self.factors is None:
            raise DemcalError("the factor bounds are unknown; give factors (low/high) to use actual units",
                              field="factors")
        actual = np.atleast_2d(np.asarray(actual, dtype=float))
        return np.column_stack([f.to_coded(actual[:, j]) for j, f in enumerate(self.factors)])

    def gradient(self, coded) -> np.ndarray:
        """d yhat / d coded at one point (k,)."""
        z = np.asarray(coded, dtype=float).ravel()
        g = np.zeros(len(z))
        for b, e in zip(self.coefficient_values, self.powers):
            for j in range(len(z)):
                if e[j] == 0:
                    continue
                d = e.copy()
                d[j] -= 1
                g[j] += b * e[j] * np.prod(z**d)
        return g

    def prediction_se(self, coded, n_future: int = 1) -> np.ndarray:
        """Standard error for the mean of ``n_future`` new runs: sqrt(MSE (1/m + x'(X'X)^-1 x))."""
        X = self._x(coded)
        lev = np.einsum("ij,jk,ik->i", X, self.xtx_inv, X)
        return np.sqrt(self.mse * (1.0 / n_future + lev))

    def mean_se(self, coded) -> np.ndarray:
        """Standard error of the fitted mean: sqrt(MSE x'(X'X)^-1 x)."""
        X = self._x(coded)
        return np.sqrt(self.mse * np.einsum("ij,jk,ik->i", X, self.xtx_inv, X))

    def prediction_interval(self, coded, alpha: float = 0.05, n_future: int = 1) -> np.ndarray:
        """(n, 2) two-sided prediction interval, Design-Expert's "95% PI low/high"."""
        # PI = yhat -/+ t(1 - alpha/2, df_res) * SE_pred
        t = stats.t.ppf(1 - alpha / 2, self.residual_df)
        y = self.predict(coded)
        se = self.prediction_se(coded, n_future)
        return np.column_stack([y - t * se, y + t * se])

    def confidence_interval(self, coded, alpha: float = 0.05) -> np.ndarray:
        """(n, 2) confidence interval of the mean response."""
        t = stats.t.ppf(1 - alpha / 2, self.residual_df)
        y = self.predict(coded)
        se = self.mean_se(coded)
        return np.column_stack([y - t * se, y + t * se])

    def coefficient_ci(self, alpha: float = 0.05) -> np.ndarray:
        """(p, 2) confidence intervals of the coded coefficients."""
        t = stats.t.ppf(1 - alpha / 2, self.residual_df)
        b, se = self.coefficient_values, self.std_errors
        return np.column_stack([b - t * se, b + t * se])

    def actual_coefficients(self) -> dict[str, float]:
        """The same polynomial in actual units (needs ``factors``), term name -> coefficient."""
        if self.factors is None:
            raise DemcalError("the factor bounds are unknown; give factors (low/high) for the "
                              "equation in actual units", field="factors")
        k = len(self.factor_names)
        poly: dict[tuple, float] = {}
        # substitute coded z_j = (x_j - centre_j) / half_range_j into every term and expand
        for b, e in zip(self.coefficient_values, self.powers):
            term = {tuple([0] * k): float(b)}
            for j, f in enumerate(self.factors):
                lin = {0: -f.centre / f.half_range, 1: 1.0 / f.half_range}
                for _ in range(int(e[j])):
                    new: dict[tuple, float] = {}
                    for mono, c in term.items():
                        for dp, cc in lin.items():
                            m = list(mono)
                            m[j] += dp
                            new[tuple(m)] = new.get(tuple(m), 0.0) + c * cc
                    term = new
            for mono, c in term.items():
                poly[mono] = poly.get(mono, 0.0) + c
        return {term_name(e, self.factor_names): poly.get(tuple(int(v) for v in e), 0.0) for e in self.powers}

    def equation(self, actual: bool = False, digits: int = 4) -> str:
        """``y = b0 + b1*X2 + ...`` in coded (default) or actual units."""
        coefs = self.actual_coefficients() if actual else self.coefficients
        parts = [f"{coefs['Intercept']:.{digits}g}"]
        for t, c in coefs.items():
            if t == "Intercept":
                continue
            parts.append(f"{'-' if c < 0 else '+'} {abs(c):.{digits}g}*{t}")
        return " ".join(parts)

    def fit_statistics(self) -> dict[str, float]:
        return {"r2": self.r2, "adj_r2": self.adj_r2, "pred_r2": self.pred_r2,
                "cv_percent": self.cv_percent, "adeq_precision": self.adeq_precision,
                "std_dev": self.std_dev, "mean": self.mean, "press": self.press}

    def to_dict(self) -> dict:
        clean = lambda v: None if not np.isfinite(v) else float(v)  # noqa: E731
        out = {
            "model": self.model,
            "factors": list(self.factor_names),
            "coefficients": self.coefficients,
            "anova": [r.to_dict() for r in self.anova],
            "fit": {k: clean(v) for k, v in self.fit_statistics().items()},
            "coefficient_details": [
                {"term": t, "estimate": float(b), "std_error": float(s), "ci_low": float(lo),
                 "ci_high": float(hi), "vif": clean(v)}
                for t, b, s, (lo, hi), v in zip(self.terms, self.coefficient_values, self.std_errors,
                                                self.coefficient_ci(), self.vif)
            ],
            "equation_coded": self.equation(),
            "notes": list(self.notes),
        }
        if self.factors is not None:
            out["coefficients_actual"] = self.actual_coefficients()
            out["equation_actual"] = self.equation(actual=True, digits=6)
            out["bounds"] = {f.label: [f.low, f.high] for f in self.factors}
        return out

    def summary(self) -> str:
        """A plain-text Design-Expert-like report (ANOVA, fit statistics, coefficients, equation)."""
        lines = [f"ANOVA for {self.model} model (Type III partial sums of squares)",
                 f"{'Source':<14}{'Sum of Sq':>12}{'df':>5}{'Mean Sq':>12}{'F value':>10}{'p-value':>10}"]
        for r in self.anova:
            f = "" if not np.isfinite(r.f) else f"{r.f:.2f}"
            lines.append(f"{r.source:<14}{r.sum_sq:>12.4g}{r.df:>5d}{r.mean_sq:>12.4g}{f:>10}"
                         f"{format_p(r.p):>10}")
        fs = self.fit_statistics()
        lines += ["", f"Std. Dev. {fs['std_dev']:.4g}   Mean {fs['mean']:.4g}   C.V. % {fs['cv_percent']:.2f}",
                  f"R2 {fs['r2']:.4f}   Adjusted R2 {fs['adj_r2']:.4f}   Predicted R2 {fs['pred_r2']:.4f}   "
                  f"Adeq Precision {fs['adeq_precision']:.3f}", "",
                  f"{'Term':<14}{'Coefficient':>12}{'Std Err':>10}{'VIF':>8}"]
        for t, b, s, v in zip(self.terms, self.coefficient_values, self.std_errors, self.vif):
            vtxt = "" if not np.isfinite(v) else f"{v:.2f}"
            lines.append(f"{t:<14}{b:>12.4g}{s:>10.4g}{vtxt:>8}")
        lines += ["", "Coded: y = " + self.equation()]
        if self.factors is not None:
            lines.append("Actual: y = " + self.equation(actual=True, digits=6))
        lines += list(self.notes)
        return "\n".join(lines)


def format_p(p: float) -> str:
    """p-value as Design-Expert prints it: 4 decimals, ``< 0.0001`` below."""
    if p is None or not np.isfinite(p):
        return ""
    return "< 0.0001" if p < 1e-4 else f"{p:.4f}"


def fit_response_surface(coded, response, factor_names, model: str = "quadratic",
                         factors=None) -> ResponseSurface:
    """Least-squares fit of a linear / 2FI / quadratic model in coded units with its ANOVA.

    ``factors`` (one :class:`Factor` per column, optional) gives the coding so the model
    can also be written and evaluated in actual units.
    """
    coded = np.atleast_2d(np.asarray(coded, dtype=float))
    y = np.asarray(response, dtype=float).ravel()
    names = tuple(factor_names)
    n, k = coded.shape
    if len(names) != k:
        raise DemcalError(f"got {len(names)} factor names for {k} columns", field="factor_names")
    if y.size != n:
        raise DemcalError(f"got {y.size} responses for {n} runs", field="response")
    if not (np.all(np.isfinite(coded)) and np.all(np.isfinite(y))):
        raise DemcalError("contains missing or non-finite values; fill in every run", field="response")
    if factors is not None:
        factors = tuple(factors)
        if len(factors) != k:
            raise DemcalError(f"got {len(factors)} factors for {k} columns", field="factors")
    powers = model_terms(k, model)
    p = powers.shape[0]
    terms = tuple(term_name(e, names) for e in powers)
    if n < p + 1:
        raise DemcalError(
            f"the {model} model in {k} factors has {p} terms but the design has only {n} runs; "
            f"it needs at least {p + 1} runs (one left for error): add runs or choose a smaller model",
            field="model")
    X = model_matrix(coded, powers)
    if np.linalg.matrix_rank(X) < p:
        alias = _first_aliased_term(X, terms)
        raise DemcalError(f"term {alias} is aliased (the design cannot estimate it); choose a smaller "
                          "model or a design that supports it", field="model")
    big = float(np.max(np.abs(y)))
    if big > MAX_ABS_RESPONSE:
        raise DemcalError(f"holds {big:.3g}; sums of squares of responses beyond ~{MAX_ABS_RESPONSE:.0e} overflow "
                          "a float, so the ANOVA would be inf/nan: check the column, or change its unit",
                          field="response")
    if np.ptp(y) == 0:
        raise DemcalError(f"every run has the same response {y[0]:g}: there is no variation to fit or test; "
                          "check that the response column holds the measured values", field="response")
    xtx_inv = np.linalg.inv(X.T @ X)
    beta = xtx_inv @ X.T @ y
    fitted = X @ beta
    resid = y - fitted
    df_res = n - p
    ss_res = float(resid @ resid)
    ss_tot = float(((y - y.mean()) ** 2).sum())
    if not (np.all(np.isfinite(beta)) and np.isfinite(ss_res) and np.isfinite(ss_tot)):
        raise DemcalError("the fit overflowed (non-finite coefficients or sums of squares); check the response "
                          "values, or rescale them", field="response")
    mse = ss_res / df_res
    anova: list[AnovaRow] = []
    ss_model = ss_tot - ss_res
    df_model = p - 1
    # model F = MS_model / MS_residual
    f_model = (ss_model / df_model) / mse if mse > 0 else float("inf")
    anova.append(AnovaRow("Model", ss_model, df_model, ss_model / df_model, f_model,
                          float(stats.f.sf(f_model, df_model, df_res))))
    for j in range(1, p):
        # Type III partial SS of one term
        ss = float(beta[j] ** 2 / xtx_inv[j, j])
        f = ss / mse if mse > 0 else float("inf")
        anova.append(AnovaRow(terms[j], ss, 1, ss, f, float(stats.f.sf(f, 1, df_res))))
    anova.append(AnovaRow("Residual", ss_res, df_res, mse))
    groups = _replicate_groups(coded)
    n_unique = int(groups.max()) + 1
    df_pe = n - n_unique
    df_lof = n_unique - p
    notes = []
    if df_pe > 0:
        means = np.bincount(groups, weights=y) / np.bincount(groups)
        ss_pe = float(((y - means[groups]) ** 2).sum())
        ss_lof = ss_res - ss_pe
        if df_lof > 0:
            ms_pe = ss_pe / df_pe
            f_lof = (ss_lof / df_lof) / ms_pe if ms_pe > 0 else float("inf")
            anova.append(AnovaRow("Lack of fit", ss_lof, df_lof, ss_lof / df_lof, f_lof,
                                  float(stats.f.sf(f_lof, df_lof, df_pe))))
        else:
            notes.append("No lack-of-fit test: the model uses every distinct design point.")
        anova.append(AnovaRow("Pure error", ss_pe, df_pe, ss_pe / df_pe))
    else:
        notes.append("No lack-of-fit test: no replicated runs for a pure-error estimate.")
    anova.append(AnovaRow("Total", ss_tot, n - 1, ss_tot / (n - 1)))
    r2 = 1 - ss_res / ss_tot if ss_tot > 0 else float("nan")
    adj_r2 = 1 - (ss_res / df_res) / (ss_tot / (n - 1)) if ss_tot > 0 else float("nan")
    lev = np.einsum("ij,jk,ik->i", X, xtx_inv, X)
    if np.any(lev > 1 - 1e-10):
        press = float("nan")
        notes.append("Predicted R2 undefined: a run has leverage 1.")
    else:
        # PRESS from the leave-one-out residuals e_i / (1 - h_ii)
        press = float(((resid / (1 - lev)) ** 2).sum())
    pred_r2 = 1 - press / ss_tot if ss_tot > 0 else float("nan")
    std_dev = float(np.sqrt(mse))
    cv = 100 * std_dev / float(y.mean()) if y.mean() != 0 else float("nan")
    # Adeq Precision (Design-Expert): range of predictions over sqrt(p * MSE / n)
    adeq = float((fitted.max() - fitted.min()) / np.sqrt(p * mse / n)) if mse > 0 else float("inf")
    se = np.sqrt(mse * np.diag(xtx_inv))
    vif = np.full(p, np.nan)
    if p > 2:
        Z = X[:, 1:] - X[:, 1:].mean(axis=0)
        norms = np.sqrt((Z**2).sum(axis=0))
        R = (Z.T @ Z) / np.outer(norms, norms)
        # VIF_j = diagonal of the inverse correlation matrix of the model columns
        vif[1:] = np.diag(np.linalg.inv(R))
    elif p == 2:
        vif[1] = 1.0
    ro = lambda a: _ro(a)  # noqa: E731
    return ResponseSurface(
        factor_names=names, model=model, terms=terms, powers=ro(powers), coefficient_values=ro(beta),
        std_errors=ro(se), vif=ro(vif), anova=tuple(anova), r2=float(r2), adj_r2=float(adj_r2),
        pred_r2=float(pred_r2), cv_percent=float(cv), adeq_precision=adeq, std_dev=std_dev,
        mean=float(y.mean()), press=press, residual_df=int(df_res), mse=float(mse), xtx_inv=ro(xtx_inv),
        coded=ro(coded), response=ro(y), fitted=ro(fitted), factors=factors, notes=tuple(notes))


def _ro(a) -> np.ndarray:
    a = np.array(a)
    a.setflags(write=False)
    return a
