"""`demcal doe ...`: designs, response-surface analysis, optimum, verification.

Thin: parses options, calls demcal.doe, prints a Design-Expert-like table (rich) or JSON.
Heavy imports (numpy, scipy) happen inside the commands.
"""

from __future__ import annotations

import math
import sys
import warnings
from enum import Enum
from pathlib import Path
from typing import Optional

import typer

from demcal.dem.materials import PAPER_CODES
from rich.console import Console
from rich import box
from rich.table import Table as RichTable

from demcal.errors import DemcalError, prepare_output_file, strict_json, warn

app = typer.Typer(name="doe", help="Designed experiments: designs, ANOVA, optimum, verification.",
                  no_args_is_help=True)
console = Console()
err_console = Console(stderr=True)

# paper presets: Table 2 ranges (X1..X6) and Table 8 levels (X2, X3, X5)
PAPER_TABLE2 = "X1=0.01:0.09,X2=0.8:1.0,X3=0.01:0.2,X4=0.01:0.2,X5=0.6:0.8,X6=0.01:0.05"
PAPER_TABLE8 = "X2=0.85:0.95,X3=0.05:0.15,X5=0.65:0.75"


class DesignKind(str, Enum):
    pb = "pb"
    bbd = "bbd"
    ccd = "ccd"
    steepest = "steepest"


class ModelKind(str, Enum):
    linear = "linear"
    twofi = "2fi"
    quadratic = "quadratic"
    screening = "screening"


class Levels(str, Enum):
    auto = "auto"
    coded = "coded"
    actual = "actual"


def _floats(text: str | None, field: str) -> list[float] | None:
    if text is None:
        return None
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise DemcalError(f"cannot read {text!r}; give comma-separated numbers", field=field) from None
    if not values:
        raise DemcalError(f"got {text!r}; give comma-separated numbers", field=field)
    if not all(math.isfinite(v) for v in values):
        raise DemcalError(f"got {text!r}; every value must be a finite number", field=field)
    return values


def _finite(value: float, field: str) -> float:
    if not math.isfinite(value):
        raise DemcalError(f"must be a finite number, got {value}", field=field)
    return value


def _echo_json(data) -> None:
    """Strict JSON on stdout: a NaN or inf that reached here is written as null, never as NaN."""
    typer.echo(strict_json(data))


# the paper's factor codes (Table 2) and the parameter names the study uses
PAPER_NAMES = {code: name for name, code in PAPER_CODES.items()}


def _factors(text: str, paper: bool = False):
    from demcal.doe.factors import Factor, parse_bounds

    bounds = parse_bounds(text)
    if not bounds:
        raise DemcalError("give factors as NAME=LOW:HIGH,... e.g. X2=0.85:0.95,X3=0.05:0.15",
                          field="--factors")
    if paper:
        return [Factor(PAPER_NAMES[c], lo, hi, code=c) for c, (lo, hi) in bounds.items()]
    return [Factor(name, lo, hi) for name, (lo, hi) in bounds.items()]


def _labels(text: str) -> list[str]:
    labels = [s.strip() for s in text.split(",") if s.strip()]
    if not labels:
        raise DemcalError("name the factor columns, e.g. --factors X2,X3,X5", field="--factors")
    return labels


def _note(msg: str) -> None:
    if msg:
        err_console.print(f"[dim]{msg}[/dim]", highlight=False, soft_wrap=True)


def _fmt(v, digits: int = 4) -> str:
    import math

    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return ""
    return f"{v:.{digits}g}"


@app.command()
def design(
    kind: DesignKind = typer.Argument(..., help="pb (Plackett-Burman), bbd (Box-Behnken), "
                                      "ccd (central composite) or steepest (steepest-ascent path)"),
    factors: Optional[str] = typer.Option(None, "--factors", "-f",
                                          help="NAME=LOW:HIGH,... (actual units; LOW = coded -1)"),
    paper: bool = typer.Option(False, "--paper", help="use the paper's factors: Table 2 (pb, steepest: "
                               "X2,X3,X5) or Table 8 (bbd, ccd)"),
    runs: Optional[int] = typer.Option(None, "--runs", min=1, max=1000,
                                       help="pb: run count (multiple of 4); steepest: path length"),
    center: Optional[int] = typer.Option(None, "--center", min=0, max=100, help="centre points (bbd default 5, ccd 6)"),
    alpha: str = typer.Option("rotatable", "--alpha", help="ccd axial distance: rotatable, orthogonal, face or a number"),
    effects: Optional[str] = typer.Option(None, "--effects", help="steepest: effect per factor (sign = direction)"),
    steps: Optional[str] = typer.Option(None, "--steps", help="steepest: step per factor, actual units"),
    start: Optional[str] = typer.Option(None, "--start", help="steepest: start per factor, actual units"),
    seed: Optional[int] = typer.Option(None, "--seed", min=0, help="randomise the run order with this seed"),
    response: Optional[str] = typer.Option(None, "--response", help="add an empty response column"),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="write the run sheet to this CSV"),
) -> None:
    """Make a design and write its run sheet (actual and coded levels, std and run order)."""
    from demcal.doe import designs

    if out is not None:
        prepare_output_file(out, field="--out")
    if response is not None and not response.strip():
        raise DemcalError("give the response column a name, e.g. --response angle", field="--response")
    if factors is None and not paper:
        raise DemcalError("give the factors (NAME=LOW:HIGH,...) or --paper", field="--factors")
    from_paper = factors is None
    if factors is None:
        if kind in (DesignKind.bbd, DesignKind.ccd):
            factors = PAPER_TABLE8
        elif kind == DesignKind.steepest:
            factors = "X2=0.8:1.0,X3=0.01:0.2,X5=0.6:0.8"
        else:
            factors = PAPER_TABLE2
    fs = _factors(factors, paper=from_paper)
    if kind == DesignKind.pb:
        d = designs.plackett_burman(fs, n_runs=runs, seed=seed)
    elif kind == DesignKind.bbd:
        d = designs.box_behnken(fs, n_center=5 if center is None else center, seed=seed)
    elif kind == DesignKind.ccd:
        a = alpha if alpha in ("rotatable", "orthogonal", "face") else _floats(alpha, "--alpha")
        if isinstance(a, list) and len(a) != 1:
            raise DemcalError(f"give one axial distance or rotatable, orthogonal, face; got {alpha!r}", field="--alpha")
        a = a[0] if isinstance(a, list) else a
        d = designs.central_composite(fs, alpha=a, n_center=center, seed=seed)
    else:
        eff = _floats(effects, "--effects")
        if eff is None:
            if not paper:
                raise DemcalError("a steepest-ascent path needs the effects (their signs give the "
                                  "direction), e.g. --effects 1.92,1.59,0.82", field="--effects")
            eff = [1.92, 1.59, 0.82]  # Table 6 effects of X2, X3, X5
            steps = steps or "0.05,0.05,0.05"
        d = designs.steepest_ascent(fs, eff, steps=_floats(steps, "--steps"), start=_floats(start, "--start"),
                                    n_runs=5 if runs is None else runs)
    _print_design(d, title=f"{d.kind} design: {d.n_runs} runs" + (f", run order seed {seed}" if seed is not None else ""))
    if out is not None:
        d.to_csv(out, response_column=response)
        console.print(f"wrote {out}")


# Design-Expert's factor letters (no I, which reads as the intercept)
FACTOR_LETTERS = "ABCDEFGHJKLMNOPQRSTUVWXYZ"
SHORT_LABEL = 6  # longer factor labels become letters in the printed design table


def _short_labels(factors) -> list[str]:
    """Column headers: the factors' labels (the paper's X1..X6) when all are short, else A, B, C, ..."""
    labels = [f.label for f in factors]
    if all(len(lab) <= SHORT_LABEL for lab in labels) or len(labels) > len(FACTOR_LETTERS):
        return labels
    return list(FACTOR_LETTERS[: len(labels)])


def _coded_signs(levels) -> str:
    """Coded levels as the design books write them: - low, 0 centre, + high; other levels as numbers."""
    out = []
    for c in levels:
        nearest = round(float(c))
        if abs(c - nearest) < 1e-9 and nearest in (-1, 0, 1):
            out.append({-1: "-", 0: "0", 1: "+"}[nearest])
        else:
            out.append(f"{c:+.3g}")
    return " ".join(out)


def _design_layouts(d, title: str, short: list[str]) -> list[RichTable]:
    """The design table from widest to narrowest. Widest: every actual, coded and dummy level in its
    own column. Then the coded levels as one column of signs (the design books' + / -), without the
    dummy columns (only the analysis needs them; the run sheet keeps them), and last the signs alone
    (the legend gives each sign's actual level)."""
    sequence = d.run_sequence()
    span = f"{short[0]}..{short[-1]}" if len(short) > 1 else short[0]
    dummy_span = f"{d.dummy_names[0]}..{d.dummy_names[-1]}" if len(d.dummy_names) > 1 else "".join(d.dummy_names)

    def table(actual: bool, signs: bool, dummies: bool) -> RichTable:
        tab = RichTable(title=title, box=box.SIMPLE_HEAD)
        tab.add_column("std", justify="right")
        tab.add_column("run", justify="right")
        if actual:
            for lab in short:
                tab.add_column(lab, justify="right")
        if signs:
            tab.add_column(f"coded {span}", no_wrap=True)
            if dummies and d.dummy_names:
                tab.add_column(f"dummies {dummy_span}", no_wrap=True)
        else:
            for lab in short:
                tab.add_column(f"{lab} coded", justify="right")
            for name in d.dummy_names if dummies else ():
                tab.add_column(name, justify="right")
        for i in sequence:
            cells = [str(i + 1), str(int(d.run_order[i]))]
            if actual:
                cells += [f"{v:.6g}" for v in d.actual[i]]
            if signs:
                cells.append(_coded_signs(d.coded[i]))
                if dummies and d.dummy_names:
                    cells.append(_coded_signs(d.dummy_coded[i]))
            else:
                cells += [f"{v:.6g}" for v in d.coded[i]]
                cells += [f"{v:.6g}" for v in d.dummy_coded[i]] if dummies and d.dummy_names else []
            tab.add_row(*cells)
        return tab

    return [table(actual=True, signs=False, dummies=True), table(actual=True, signs=True, dummies=True),
            table(actual=True, signs=True, dummies=False), table(actual=False, signs=True, dummies=True),
            table(actual=False, signs=True, dummies=False)]


def _print_design(d, title: str) -> None:
    """The run sheet in the widest layout that fits the terminal (no header cut to '...'), then a
    legend naming each factor with its low (-), high (+) and centre (0) levels."""
    short = _short_labels(d.factors)
    layouts = _design_layouts(d, title, short)
    chosen = next((t for t in layouts if _natural_width(t) <= console.width), layouts[-1])
    console.print(chosen)
    width = max(map(len, short))
    centre = bool((d.coded == 0).any())
    for lab, f in zip(short, d.factors):
        names = [n for n in dict.fromkeys((f.name, f.label)) if n != lab]
        named = f"  {' '.join(names if len(names) < 2 else [names[0], f'({names[1]})'])}" if names else ""
        levels = f"- = {f.low:.6g}, + = {f.high:.6g}" + (f", 0 = {f.centre:.6g}" if centre else "")
        console.print(f"  {lab:<{width}}{named}: {levels}", highlight=False)
    shown = [c.header for c in chosen.columns]
    if d.dummy_names and any(h.startswith(("dummies", d.dummy_names[0])) for h in shown):
        console.print(f"  {', '.join(d.dummy_names)}: the unused Plackett-Burman columns (the screening's "
                      "error term)", highlight=False)
    console.print("  --out FILE writes the run sheet with every actual, coded and dummy level", highlight=False)


def _natural_width(table: RichTable) -> int:
    """Width the table takes when nothing is squeezed (rendered on a very wide, invisible console)."""
    import io

    wide = Console(width=10_000, file=io.StringIO(), color_system=None)
    wide.print(table)
    return max(len(line.rstrip()) for line in wide.file.getvalue().splitlines())


def _load(file: Path, factors: str, response: str, levels: Levels, bounds: Optional[str]):
    from demcal.doe.factors import parse_bounds
    from demcal.doe.table import read_table, table_design

    table = read_table(file)
    if response in _labels(factors):
        raise DemcalError(f"{response!r} is also a factor column; the response is the measured column "
                          "(e.g. angle)", field="--response")
    td = table_design(table, _labels(factors), levels=levels.value,
                      bounds=parse_bounds(bounds) if bounds else None)
    y = table.column(response)
    return td, y


def _print_surface(s) -> None:
    from demcal.doe.surface import format_p

    tab = RichTable(title=f"ANOVA for {s.model} model (Type III partial sums of squares)", box=box.SIMPLE_HEAD)
    for c in ("Source", "Sum Sq", "df", "Mean Sq", "F", "p-value", ""):
        tab.add_column(c, justify="left" if c in ("Source", "") else "right")
    for r in s.anova:
        verdict = ""
        if r.source in ("Model", "Lack of fit"):  # Design-Expert marks these two lines only
            verdict = "significant" if r.p < 0.05 else "not significant"
        f = "" if r.f != r.f else f"{r.f:.2f}"
        tab.add_row(r.source, _fmt(r.sum_sq), str(r.df), _fmt(r.mean_sq), f, format_p(r.p), verdict)
    console.print(tab)
    fit = RichTable(title="Fit statistics", show_header=False)
    fit.add_column(justify="left")
    fit.add_column(justify="right")
    fit.add_column(justify="left")
    fit.add_column(justify="right")
    fs = s.fit_statistics()
    fit.add_row("Std. Dev.", f"{fs['std_dev']:.4f}", "R²", f"{fs['r2']:.4f}")
    fit.add_row("Mean", f"{fs['mean']:.4f}", "Adjusted R²", f"{fs['adj_r2']:.4f}")
    fit.add_row("C.V. %", f"{fs['cv_percent']:.2f}", "Predicted R²", f"{fs['pred_r2']:.4f}")
    fit.add_row("PRESS", _fmt(fs["press"]), "Adeq Precision", f"{fs['adeq_precision']:.3f}")
    console.print(fit)
    co = RichTable(title="Coefficients in coded units", box=box.SIMPLE_HEAD)
    for c in ("Term", "Estimate", "df", "Std. Error", "95% CI low", "95% CI high", "VIF"):
        co.add_column(c, justify="left" if c == "Term" else "right")
    for t, b, se, (lo, hi), v in zip(s.terms, s.coefficient_values, s.std_errors, s.coefficient_ci(), s.vif):
        co.add_row(t, f"{b:.4f}", "1", f"{se:.4f}", f"{lo:.4f}", f"{hi:.4f}", "" if v != v else f"{v:.2f}")
    console.print(co)
    console.print(f"[bold]Coded:[/bold]  y = {s.equation()}", highlight=False)
    if s.factors is not None:
        console.print(f"[bold]Actual:[/bold] y = {s.equation(actual=True, digits=6)}", highlight=False)
    for n in s.notes:
        console.print(f"[dim]{n}[/dim]")


def _print_screening(res) -> None:
    from demcal.doe.surface import format_p

    tab = RichTable(title="Screening analysis (main effects; error from the unused columns)", box=box.SIMPLE_HEAD)
    for c in ("Source", "Effect", "Sum of Squares", "Contribution %", "F-value", "p-value", ""):
        tab.add_column(c, justify="left" if c in ("Source", "") else "right")
    stars = lambda p: "**" if p < 0.01 else ("*" if p < 0.05 else "")  # noqa: E731
    tab.add_row("Model", "", _fmt(res.model_sum_sq), "", f"{res.model_f:.2f}", format_p(res.model_p),
                stars(res.model_p))
    for r in res.rows:
        tab.add_row(r.factor, f"{r.effect:.4g}", _fmt(r.sum_sq), f"{r.contribution_pct:.2f}", f"{r.f:.2f}",
                    format_p(r.p), stars(r.p))
    tab.add_row("Residual", "", _fmt(res.residual_sum_sq), f"df {res.residual_df}", "", "", "")
    console.print(tab)
    console.print(f"R² = {res.r2:.4f}, adjusted R² = {res.adj_r2:.4f}; order of effect: "
                  f"{', '.join(res.ranking())}; significant (p < 0.05): {', '.join(res.significant()) or 'none'}",
                  highlight=False)


@app.command()
def analyze(
    file: Path = typer.Argument(..., help="CSV with one row per run"),
    factors: str = typer.Option(..., "--factors", help="factor columns, e.g. X2,X3,X5"),
    response: str = typer.Option(..., "--response", help="response column, e.g. angle"),
    model: ModelKind = typer.Option(ModelKind.quadratic, "--model",
                                    help="linear, 2fi, quadratic, or screening (Plackett-Burman, as Table 6)"),
    levels: Levels = typer.Option(Levels.auto, "--levels", help="are the factor columns coded or actual? "
                                  "auto infers it and says so"),
    bounds: Optional[str] = typer.Option(None, "--bounds", help="NAME=LOW:HIGH,... coded -1/+1 in actual units"),
    as_json: bool = typer.Option(False, "--json", help="print JSON instead of tables"),
) -> None:
    """Fit a response surface (or a screening model) with its ANOVA, as Design-Expert prints it."""
    td, y = _load(file, factors, response, levels, bounds)
    if model == ModelKind.screening:
        from demcal.doe.screening import analyze_screening

        res = analyze_screening(td.coded, y, factor_names=td.labels)
        _note(td.message)  # after the fit, so that a user error stays one line
        if as_json:
            _echo_json(res.to_dict())
        else:
            _print_screening(res)
        return
    from demcal.doe.surface import fit_response_surface

    s = fit_response_surface(td.coded, y, td.labels, model=model.value, factors=td.factors)
    _note(td.message)
    if as_json:
        _echo_json(s.to_dict())
    else:
        _print_surface(s)


@app.command()
def optimize(
    file: Path = typer.Argument(..., help="CSV with one row per run"),
    factors: str = typer.Option(..., "--factors", help="factor columns, e.g. X2,X3,X5"),
    response: str = typer.Option(..., "--response", help="response column"),
    target: float = typer.Option(..., "--target", help="target response (the physical value)"),
    model: ModelKind = typer.Option(ModelKind.quadratic, "--model", help="linear, 2fi or quadratic"),
    levels: Levels = typer.Option(Levels.auto, "--levels", help="coded, actual or auto"),
    bounds: Optional[str] = typer.Option(None, "--bounds", help="NAME=LOW:HIGH,... coded -1/+1 in actual units"),
    starts: int = typer.Option(40, "--starts", min=0, max=10000, help="random starting points besides the design points"),
    seed: int = typer.Option(0, "--seed", min=0, help="seed of the random starting points"),
    n_future: int = typer.Option(1, "--confirmation-runs", min=1, max=10000,
                                 help="the prediction interval covers the mean of this many runs"),
    as_json: bool = typer.Option(False, "--json", help="print JSON instead of tables"),
) -> None:
    """Factor settings inside the design bounds whose predicted response equals the target."""
    from demcal.doe.optimize import optimize_to_target
    from demcal.doe.surface import fit_response_surface

    if model == ModelKind.screening:
        raise DemcalError("optimize needs a response-surface model: linear, 2fi or quadratic", field="--model")
    _finite(target, "--target")
    td, y = _load(file, factors, response, levels, bounds)
    s = fit_response_surface(td.coded, y, td.labels, model=model.value, factors=td.factors)
    o = optimize_to_target(s, target, n_starts=starts, seed=seed, n_future=n_future)
    _note(td.message)
    if as_json:
        _echo_json(o.to_dict())
        return
    tab = RichTable(title=f"Solutions for target {target:g} (ranked by desirability, then prediction SE)",
                    box=box.SIMPLE_HEAD)
    tab.add_column("#", justify="right")
    units = "actual" if o.actual is not None else "coded"
    for lab in o.labels:
        tab.add_column(f"{lab} ({units})", justify="right")
    for c in ("predicted", "desirab.", "SE pred"):
        tab.add_column(c, justify="right")
    for i, sol in enumerate(o.solutions[:10], 1):
        vals = sol.actual if sol.actual is not None else sol.coded
        tab.add_row(str(i), *[f"{v:.4g}" for v in vals], f"{sol.predicted:.4f}", f"{sol.desirability:.3f}",
                    f"{sol.prediction_se:.4f}")
    console.print(tab)
    lo, hi = o.prediction_interval
    clo, chi = o.confidence_interval
    where = ", ".join(f"{lab} = {v:.4g}" for lab, v in zip(o.labels, o.actual if o.actual is not None else o.coded))
    coded = ", ".join(f"{v:+.3f}" for v in o.coded)
    console.print(f"[bold]Selected:[/bold] {where} (coded {coded}); predicted {o.predicted:.4f}, desirability "
                  f"{o.desirability:.3f}; 95% CI [{clo:.4f}, {chi:.4f}]; 95% PI ({n_future} run"
                  f"{'s' if n_future > 1 else ''}) [{lo:.4f}, {hi:.4f}]", highlight=False)
    console.print(o.description, highlight=False)


@app.command()
def verify(
    file: Optional[Path] = typer.Argument(None, help="CSV of verification runs"),
    response: str = typer.Option("angle", "--response", help="column of the verification values"),
    values: Optional[str] = typer.Option(None, "--values", help="verification values, comma-separated (instead of FILE)"),
    target: Optional[float] = typer.Option(None, "--target", help="physical value (default: mean of --physical)"),
    physical: Optional[Path] = typer.Option(None, "--physical", help="CSV of physical replicates (Welch test)"),
    physical_column: Optional[str] = typer.Option(None, "--physical-column", help="its column (default: --response)"),
    alpha: float = typer.Option(0.05, "--alpha", help="significance level"),
    margin: Optional[float] = typer.Option(None, "--margin", help=(
        "equivalence margin (deg): also run the TOST, is the mean within target +- margin with confidence? "
        "(the study's verification.test = 'equivalence')")),
    as_json: bool = typer.Option(False, "--json", help="print JSON"),
) -> None:
    """Verification runs vs the physical value: mean, Eq. 5 relative error, t-test (Welch with replicates);
    with --margin also the equivalence test (two one-sided t-tests) and the 95 % CI of the mean."""
    from demcal.doe.table import read_table
    from demcal.doe.verify import VerificationWarning, equivalence_test, verify_against_target

    if (file is None) == (values is None):
        raise DemcalError("give either a CSV FILE or --values", field="values")
    if not 0 < alpha < 1:
        raise DemcalError(f"must lie between 0 and 1 (e.g. 0.05), got {alpha}", field="--alpha")
    if target is not None:
        _finite(target, "--target")
    if margin is not None and not (math.isfinite(margin) and margin > 0):
        raise DemcalError(f"must be a positive number of degrees (e.g. 1.0), got {margin}", field="--margin")
    if margin is not None and not alpha < 0.5:
        raise DemcalError(f"an equivalence test takes 0 < alpha < 0.5 (e.g. 0.05), got {alpha}", field="--alpha")
    v = read_table(file).column(response) if file is not None else _floats(values, "--values")
    phys = read_table(physical).column(physical_column or response) if physical is not None else None
    with warnings.catch_warnings():  # a legal-but-empty test (sd 0): one `warning:` line, not Python's two
        warnings.simplefilter("ignore", VerificationWarning)
        res = verify_against_target(v, target, physical_replicates=phys, alpha=alpha)
        # TOST against the same target (the physical replicates' mean when --target is not given)
        tost = equivalence_test(v, res.target, margin, alpha=alpha) if margin is not None else None
    if res.warning:
        warn(res.warning, field="--values" if values is not None else f"column {response}")
    if as_json:
        _echo_json({**res.to_dict(), **({"equivalence": tost.to_dict()} if tost is not None else {})})
    else:
        console.print(res.summary(), highlight=False)
        if tost is not None:
            # one line per statistic, unwrapped (the sd-0 warning is printed once, above)
            console.print(tost.summary().split("\nWarning:")[0], highlight=False, soft_wrap=True)


@app.command("relative-error")
def relative_error(
    file: Path = typer.Argument(..., help="CSV of runs (e.g. a steepest-ascent path)"),
    response: str = typer.Option(..., "--response", help="simulated response column"),
    target: float = typer.Option(..., "--target", help="physical value"),
    as_json: bool = typer.Option(False, "--json", help="print JSON"),
) -> None:
    """Eq. 5 of the paper for every row: |simulated - physical| / physical x 100 %."""
    from demcal.doe.table import read_table
    from demcal.doe.verify import relative_error_percent

    _finite(target, "--target")
    t = read_table(file)
    y = t.column(response)
    err = relative_error_percent(y, target)
    if as_json:
        _echo_json({"target": target, "values": y.tolist(), "relative_error_percent": err.tolist(),
                    "best_row": int(err.argmin()) + 1})
        return
    tab = RichTable(title=f"Relative error (Eq. 5) against {target:g}")
    for c in ("row", response, "relative error %"):
        tab.add_column(c, justify="right")
    for i, (a, e) in enumerate(zip(y, err), 1):
        tab.add_row(str(i), f"{a:g}", f"{e:.2f}")
    console.print(tab)
    console.print(f"smallest relative error: row {int(err.argmin()) + 1}", highlight=False)


if __name__ == "__main__":  # pragma: no cover
    try:
        app()
    except DemcalError as exc:
        err_console.print(f"error: {exc}")
        sys.exit(2)
