"""benchmarks/plot.py on tiny real runs: figures, the Table-3 table (checked against the event files), aggregates;
on synthetic event files: the per-run data it exports, and every table rebuilt from that data alone."""

import csv
import gzip
import io
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import ROOT, read_scalars, run_dirs, run_sweep

pytest.importorskip("matplotlib")
pytest.importorskip("rliable")


def window_by_hand(scalars):
    """A run's mean episodic return over (0.9 X, X], X its last logged step of any tag, from its event files."""
    end = max(points[-1][0] for points in scalars.values())
    return np.mean([v for x, v in scalars["charts/episodic_return"] if 0.9 * end < x <= end])


def test_plot_figures_table_and_aggregates(tmp_path):
    from benchmarks import plot

    runs = tmp_path / "runs"
    sweep = run_sweep("--methods", "ppo", "rpo", "--env-ids", "Pendulum-v1", "dm_control/pendulum-swingup-v0",
                      "--seeds", "2", "--total-timesteps", "2048", "--out", str(runs),
                      "--", "--num-steps", "1024", "--num-minibatches", "4", "--update-epochs", "1", "--no-compile",
                      cwd=tmp_path)
    assert sweep.returncode == 0, sweep.stdout + sweep.stderr
    figures = tmp_path / "figures"
    figures.mkdir()
    (figures / "README.md").write_text("a results folder's own text")  # there before: not written by plot.py
    (figures / "coefficients.md").write_text("an earlier run's")  # one plot.py writes, but not for these methods
    result = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "plot.py"), str(runs), "--out", str(figures),
                             "--smooth", "2", "--reps", "500", "--at", "2048"],
                            capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr
    wrote = result.stdout.splitlines()[-1]
    assert wrote.startswith("[plot] wrote ") and "returns.png" in wrote and "README.md" not in wrote, wrote
    assert "coefficients.md" not in wrote and "holds coefficients.md from an earlier run" in result.stderr
    assert all(plot.is_plot_output(name) for name in wrote.split(" to ")[0][len("[plot] wrote "):].split(", "))
    assert (figures / "at_steps.md").read_text().count("| 2.0k |") == 4  # each task and method at 2,048 steps
    for png in ("returns.png", "entropy.png", "aggregates.png", "improvement.png"):
        assert (figures / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and (figures / png).stat().st_size > 5000

    # the table's numbers are those of the event files: the mean of each run's episodes over the last tenth of its
    # steps, and (a column of table.csv) of its last 10 episodes
    finals, last10 = {}, {}
    for run_dir in run_dirs(runs):
        env, method, seed, _ = run_dir.name.split("__")
        scalars = read_scalars(run_dir)
        returns = [v for _, v in scalars["charts/episodic_return"]]
        key = (env.replace("dm_control-", "dm_control/"), method)
        finals.setdefault(key, []).append(window_by_hand(scalars))
        last10.setdefault(key, []).append(np.mean(returns[-10:]))
    with open(figures / "table.csv") as f:
        table = list(csv.DictReader(f))
    assert len(table) == 4
    for row in table:
        expected, final = finals[row["task"], row["method"]], last10[row["task"], row["method"]]
        assert int(row["seeds"]) == 2
        assert float(row["window_return_mean"]) == pytest.approx(np.mean(expected), abs=1e-3)
        assert float(row["window_return_std"]) == pytest.approx(np.std(expected, ddof=1), abs=1e-3)
        assert float(row["final_return_mean"]) == pytest.approx(np.mean(final), abs=1e-3)
    assert (figures / "table.md").read_text().startswith(f"_{plot.WINDOW}; table.csv and runs.csv also give the "
                                                         f"{plot.FINAL}")
    with open(figures / "runs.csv") as f:
        per_run = list(csv.DictReader(f))
    assert len(per_run) == 8 and {int(r["last_step"]) for r in per_run} == {2048}
    assert "| Pendulum-v1 |" in result.stdout

    # aggregates: DeepMind Control / 1000, Pendulum min-max over every run in the table
    pooled = np.concatenate([finals["Pendulum-v1", m] for m in ("ppo", "rpo")])
    with open(figures / "aggregates.csv") as f:
        aggregates = {(r["method"], r["metric"]): r for r in csv.DictReader(f)}
    for m in ("ppo", "rpo"):
        normalized = np.concatenate([(np.array(finals["Pendulum-v1", m]) - pooled.min()) / np.ptp(pooled),
                                     np.array(finals["dm_control/pendulum-swingup-v0", m]) / 1000])
        row = aggregates[m, "mean"]
        assert float(row["estimate"]) == pytest.approx(normalized.mean(), abs=1e-3)
        assert float(row["ci95_low"]) <= float(row["estimate"]) <= float(row["ci95_high"])
        assert (m, "IQM") in aggregates
    assert 0 <= float(aggregates["rpo > ppo", "P(improvement)"]["estimate"]) <= 1
    assert "stratified-bootstrap" in (figures / "aggregates.md").read_text()

    # one figure of a shared folder: --env-ids and --methods keep only theirs
    from benchmarks import plot

    only, progress = plot.runs_of(plot.load(runs, env_ids=["dm_control/pendulum-swingup-v0"], methods=["rpo"])[0])
    assert list(only) == [("dm_control/pendulum-swingup-v0", "rpo")] and sorted(only[list(only)[0]]) == [1, 2]
    assert {k[:2] for k in progress} == set(only)


def test_curves_band_is_the_sample_std_and_a_sweeps_coefficients_are_ordered(tmp_path, monkeypatch):
    """The curve band is the table's standard deviation (ddof 1), said in the title; a sweep's coefficients
    (`..._ent<c>`, as the entropy sweep names its runs, and `..._alpha<a>`) get colours ordered by value."""
    import matplotlib
    import matplotlib.axes
    import matplotlib.figure

    from benchmarks import plot

    bands, titles = {}, []
    fill_between, suptitle = matplotlib.axes.Axes.fill_between, matplotlib.figure.Figure.suptitle

    def record_band(ax, x, low, high, color=None, **kwargs):
        bands[ax.get_title(), len(bands)] = (np.asarray(low), np.asarray(high), matplotlib.colors.to_rgba(color))
        return fill_between(ax, x, low, high, color=color, **kwargs)

    monkeypatch.setattr(matplotlib.axes.Axes, "fill_between", record_band)
    monkeypatch.setattr(matplotlib.figure.Figure, "suptitle",
                        lambda fig, text, **kwargs: titles.append(text) or suptitle(fig, text, **kwargs))
    coefs = ["10", "0.5", "0", "0.05"]  # out of order, and by name 10 < 0.5
    methods = [f"ppo_entropy_sweep_ent{c}" for c in coefs]
    finals = [1.0, 2.0, 4.0]  # three seeds, constant curves
    runs = {("T-v0", m): {seed: {"r": [(0, v + i), (1000, v + i)]} for seed, v in enumerate(finals)}
            for i, m in enumerate(methods)}
    plot.plot_curves(runs, "r", "return", tmp_path / "r.png", smooth=1)
    assert "± one sample std (ddof 1)" in " ".join(titles[0].split())  # wrapped to the figure
    assert len(bands) == 4
    for low, high, _ in bands.values():
        assert np.allclose((high - low) / 2, np.std(finals, ddof=1))  # 1.528; ddof 0 would be 1.247
    order = sorted(coefs, key=float)
    assert plot.method_order(runs) == [f"ppo_entropy_sweep_ent{c}" for c in order]
    colors = plot.colors_of(plot.method_order(runs))
    viridis = matplotlib.colormaps["viridis"]  # the paper's six coefficients evenly along it: 0, 0.05, 0.5, 10
    assert [colors[f"ppo_entropy_sweep_ent{c}"] for c in order] == [viridis(0.9 * i / 5) for i in (0, 2, 3, 5)]
    drawn = [band[2] for _, band in sorted(bands.items(), key=lambda item: item[0][1])]  # as drawn: by value
    assert drawn == [matplotlib.colors.to_rgba(colors[f"ppo_entropy_sweep_ent{c}"]) for c in order]
    alphas = plot.colors_of(["ppo", "rpo_alpha1000", "rpo_alpha0.001", "rpo_alpha0.5", "rpo"])
    plasma = matplotlib.colormaps["plasma"]  # the paper's nine alphas evenly along it
    assert [alphas[f"rpo_alpha{a}"] for a in ("0.001", "0.5", "1000")] == [plasma(0), plasma(0.9 * 3 / 8), plasma(0.9)]
    assert alphas["ppo"] == "tab:blue" and alphas["rpo"] == "tab:red"
    assert plot.colors_of(["rpo_alpha0.5"]) == {"rpo_alpha0.5": alphas["rpo_alpha0.5"]}  # whatever else is plotted
    between = plot.colors_of(["rpo_alpha0.2"])["rpo_alpha0.2"]  # between 0.1 and 0.5, on a log scale
    assert between == plasma(0.9 * (2 + np.log10(2) / np.log10(5)) / 8)
    # no two methods of one figure share a colour and a line style, but the same method by two names (ppo and
    # ppo_normal): the dists preset's six, and unknown names, as many as the palette has colours; a family keeps
    # its colour (PPO's variants PPO's blue, RPO's RPO's red) and its variants differ by line style
    dists = [f"{b}_{d}" for b in ("ppo", "rpo") for d in ("normal", "laplace", "gumbel")]
    named = [f"method{i}" for i in range(len(plot.PALETTE))] + ["ppo", "rpo"]
    same = {frozenset({"ppo", "ppo_normal"}), frozenset({"rpo", "rpo_normal"})}
    for methods in (dists, dists + ["ppo", "rpo", "rpo_anneal"], named):
        colors = plot.colors_of(methods)
        pairs = {frozenset({m, n}) for m in methods for n in methods
                 if m != n and (colors[m], plot.line_style(m)) == (colors[n], plot.line_style(n))}
        assert pairs <= same, pairs
    family = plot.colors_of(["ppo", "ppo_gumbel", "ppo_laplace", "rpo", "rpo_anneal", "rpo_laplace"])
    assert {family[m] for m in ("ppo", "ppo_gumbel", "ppo_laplace")} == {"tab:blue"}
    assert {family[m] for m in ("rpo", "rpo_anneal", "rpo_laplace")} == {"tab:red"}
    assert len({plot.line_style(m) for m in ("rpo", "rpo_anneal", "rpo_laplace")}) == 3
    assert len({plot.line_style(m) for m in ("ppo", "ppo_gumbel", "ppo_laplace")}) == 3


def test_curves_are_drawn_only_where_every_seed_has_reached(tmp_path, monkeypatch):
    """A method's curve is its seeds' mean only over the steps they all reached: seeds whose last episodes end at
    different steps (as every sweep's do) would otherwise end the curve on the one seed that ended last, and start
    it on the seed whose smoothing window filled first."""
    import matplotlib.axes

    from benchmarks import plot

    drawn, plot_line = [], matplotlib.axes.Axes.plot
    monkeypatch.setattr(matplotlib.axes.Axes, "plot",
                        lambda ax, x, y, **kwargs: drawn.append((np.asarray(x), np.asarray(y))) or
                        plot_line(ax, x, y, **kwargs))
    finals = [1.0, 2.0, 6.0]  # constant per seed: the mean is 3 wherever all three count
    ends = [1000, 1100, 1300]  # the seeds' last logged steps
    runs = {("T-v0", "ppo"): {s: {"r": [(10 * s + k, v) for k in range(0, end - 10 * s + 1, 10)]}
                              for s, (v, end) in enumerate(zip(finals, ends), 1)}}
    plot.plot_curves(runs, "r", "return", tmp_path / "r.png", smooth=5)
    (x, y), = drawn
    assert np.allclose(y, 3.0), y  # before the fix: 1.0 first (seed 1 alone), 4.0 past 1,000, 6.0 past 1,100
    assert x[0] == 30 + 40 and x[-1] == 1000  # seed 3's first smoothed step (its 5th point), seed 1's last


def test_aggregates_intervals_are_the_same_on_every_run(tmp_path):
    """The bootstrap intervals do not depend on what drew from numpy's global generator before (rliable 1.2
    resamples from it, not from the random_state it is given)."""
    from benchmarks import plot

    runs = {("T-v0", m): {s: {"charts/episodic_return": [(1000, v)], "losses/entropy": [(1000, 1.0)]}
                          for s, v in enumerate(values, 1)}
            for m, values in {"ppo": [0.0, 3.0, 1.0, 7.0], "rpo": [2.0, 9.0, 4.0, 5.0]}.items()}
    written = []
    for state in (1, 2):
        np.random.seed(state)
        out = tmp_path / str(state)
        out.mkdir()
        plot.aggregates(runs, ["ppo", "rpo"], out, reps=200)
        written.append((out / "aggregates.csv").read_text())
    assert written[0] == written[1]


def test_an_alpha_sweep_gets_its_figure_of_final_values_against_alpha(tmp_path):
    """The ablation's figure from tiny real runs, with no hand editing: coefficients.csv holds each alpha's final
    return (the table's, over the last tenth) and final entropy (checked against the event files), coefficients.png
    plots them on a log axis."""
    runs = tmp_path / "runs"
    sweep = run_sweep("--methods", "ppo", "rpo_alpha0.5", "rpo_alpha0.01", "--env-ids", "Pendulum-v1", "--seeds", "2",
                      "--total-timesteps", "2048", "--out", str(runs), "--", "--num-steps", "512",
                      "--num-minibatches", "4", "--update-epochs", "1", "--no-compile", cwd=tmp_path)
    assert sweep.returncode == 0, sweep.stdout + sweep.stderr
    figures = tmp_path / "figures"
    result = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "plot.py"), str(runs), "--out", str(figures),
                             "--reps", "200"], capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr
    png = figures / "coefficients.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 5000
    finals = {}
    for run_dir in run_dirs(runs):
        scalars = read_scalars(run_dir)
        entropies = [v for _, v in scalars["losses/entropy"]]
        assert len(entropies) == 4  # one an iteration
        finals.setdefault(run_dir.name.split("__")[1], []).append((window_by_hand(scalars), np.mean(entropies[-10:])))
    with open(figures / "coefficients.csv") as f:
        rows = list(csv.DictReader(f))
    assert [(r["method"], float(r["coefficient"])) for r in rows] == [("rpo_alpha0.01", 0.01), ("rpo_alpha0.5", 0.5)]
    for row in rows:
        expected = np.array(finals[row["method"]])
        assert row["family"] == "rpo_alpha" and int(row["seeds"]) == 2
        assert float(row["window_return_mean"]) == pytest.approx(expected[:, 0].mean(), abs=1e-3)
        assert float(row["final_entropy_mean"]) == pytest.approx(expected[:, 1].mean(), abs=1e-3)
        assert float(row["final_entropy_std"]) == pytest.approx(expected[:, 1].std(ddof=1), abs=1e-3)
    with open(figures / "runs.csv") as f:
        per_run = {(r["method"], r["seed"]): float(r["final_entropy"]) for r in csv.DictReader(f)}
    assert sorted(per_run.values()) == pytest.approx(sorted(e for v in finals.values() for _, e in v), abs=1e-3)


def saved_texts(monkeypatch):
    """{file name: every text of the figure} for each figure plot.py saves: titles, legends, annotations."""
    import matplotlib.figure
    import matplotlib.text

    texts, savefig = {}, matplotlib.figure.Figure.savefig

    def record(fig, path, **kwargs):
        texts[Path(path).name] = " | ".join(t.get_text() for t in fig.findobj(matplotlib.text.Text))
        return savefig(fig, path, **kwargs)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", record)
    return texts


def synthetic(methods, stopped, seeds=2):
    """Constant-return runs of `methods` on T-v0, and their progress: the `stopped` ones at 1000 of 8000 steps."""
    runs = {("T-v0", m): {s: {"charts/episodic_return": [(0, i + s), (1000, i + s)], "losses/entropy": [(0, 1.0)]}
                          for s in range(1, seeds + 1)} for i, m in enumerate(methods)}
    progress = {("T-v0", m, s): (1000, 8000, "stopped_early" if m in stopped else "finished")
                for m in methods for s in range(1, seeds + 1)}
    return runs, progress


def test_stopped_runs_are_marked_in_the_shared_legend_of_many_methods(tmp_path, monkeypatch):
    """More than six methods (the entropy and alpha presets) share one legend beside the panels: a method stopped
    early says "X of Y steps" there as in a panel's own legend, never looking like a finished shorter run."""
    from benchmarks import plot

    texts = saved_texts(monkeypatch)
    methods = ["ppo"] + [f"rpo_alpha{a:g}" for a in (0.01, 0.1, 0.5, 1, 3)] + ["rpo"]
    runs, progress = synthetic(methods, stopped={"rpo_alpha0.5"})
    plot.plot_curves(runs, "charts/episodic_return", "return", tmp_path / "r.png", 1, progress)
    said = " ".join(texts["r.png"].split())  # the title is wrapped
    assert "RPO (alpha 0.5), 2 seeds; 1.0k of 8k steps" in said and "RPO (alpha 0.1), 2 seeds |" in said, said
    assert plot.STOPPED in said


def test_stopped_runs_are_marked_in_the_coefficient_outputs(tmp_path, monkeypatch):
    """coefficients.md, coefficients.csv and coefficients.png say "X of Y steps" of a coefficient (or a baseline)
    whose runs stopped early, and only of those."""
    from benchmarks import plot

    texts = saved_texts(monkeypatch)
    runs, progress = synthetic(["ppo", "rpo_alpha0.1", "rpo_alpha1", "rpo"], stopped={"rpo_alpha1", "ppo"})
    rows = plot.coefficient_rows(runs)
    md = plot.write_coefficients(rows, tmp_path, progress)
    assert md == (tmp_path / "coefficients.md").read_text().strip() and plot.STOPPED in md
    lines = {line.split(" | ")[1]: line for line in md.splitlines() if line.startswith("| T-v0")}
    assert "(2; 1.0k of 8k steps)" in lines["rpo_alpha1"] and "steps" not in lines["rpo_alpha0.1"]
    with open(tmp_path / "coefficients.csv") as f:
        assert {r["method"]: r["stopped_early"] for r in csv.DictReader(f)} == {
            "rpo_alpha0.1": "", "rpo_alpha1": "1.0k of 8k steps"}
    plot.plot_coefficients(runs, rows, tmp_path / "coefficients.png", progress)
    said = texts["coefficients.png"]
    assert said.count("1.0k of 8k steps") == 2 + 2 and "RPO (alpha 0.5), 2 seeds |" in said, said
    assert plot.STOPPED in said
    plot.write_coefficients(rows, tmp_path, {k: (v[0], v[1], "finished") for k, v in progress.items()})
    said = (tmp_path / "coefficients.md").read_text()  # finished runs: no note (the caption says what X is)
    assert "of 8k steps" not in said and plot.STOPPED not in said


def test_stopped_note_is_the_least_step_of_the_largest_schedule():
    """stopped_note does what its docstring says: the least step any stopped seed reached, of the largest schedule
    among the stopped seeds; finished seeds do not count."""
    from benchmarks import plot

    progress = {("T", "m", 1): (3000, 8000, "stopped_early"), ("T", "m", 2): (1000, 4000, "interrupted"),
                ("T", "m", 3): (500, 2_000_000, "finished"), ("T", "n", 1): (8000, 8000, "finished")}
    assert plot.stopped_note(progress, "T", "m") == "1.0k of 8k steps"
    assert plot.stopped_note(progress, "T", "n") == ""


def test_a_reference_stands_beside_its_method_and_bad_files_exit_in_one_line(tmp_path):
    """--reference: each method's published figures go into columns right after its own, one a source and step
    count, labelled with them, in the file's order; two rows of one task there share a cell; a task or method without
    one gets a dash; a reference method the runs lack goes last; a CSV without the columns exits naming them."""
    from benchmarks import plot

    path = tmp_path / "ref.csv"
    path.write_text("task,method,mean,std,seeds,steps,source\nT-v0,ppo,1.5,0.25,10,8000000,Pub\n"
                    "T-v0,ppo,2,0.5,10,8000000,Pub\nT-v0,sac,9,1,5,1000000,Other\nT-v0,ppo,3,1,3,1000000,Other\n")
    runs, progress = synthetic(["ppo", "rpo"], stopped=set())
    runs[("U-v0", "ppo")] = runs[("T-v0", "ppo")]
    md = plot.write_table(plot.table_rows(runs), plot.method_order(runs), tmp_path, progress,
                          plot.read_reference(path))
    header, _, t_row, u_row = md.splitlines()[2:]
    assert header == "| task | ppo | ppo: Pub, 8.0M | ppo: Other, 1.0M | rpo | sac: Other, 1.0M |"
    assert t_row.split(" | ")[2:] == ["1.50 ± 0.25 (10) / 2.00 ± 0.50 (10)", "3.00 ± 1.00 (3)", "2.50 ± 0.71 (2)",
                                      "9.00 ± 1.00 (5) |"]
    assert u_row.split(" | ")[2:] == ["–", "–", "–", "– |"]
    path.write_text("task,method,mean\nT-v0,ppo,1\n")
    result = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "plot.py"), str(tmp_path), "--reference",
                             str(path)], capture_output=True, text=True)
    assert result.returncode == 1 and result.stderr.strip().splitlines() == [
        f"error: cannot read the reference {path} (it needs the columns task, method, mean, std, seeds, steps, "
        "source); give a CSV with the columns task, method, mean, std, seeds, steps, source"]


def test_comparisons_against_ppo_are_an_exact_permutation_test(tmp_path, monkeypatch):
    """comparisons.md: 3 seeds of 4, 5, 6 against PPO's 1, 2, 3 differ by +3, win all 9 pairs, and only 2 of the
    20 splits of the six (this one and its mirror) differ as much: p = 0.1, the least 3 against 3 can give; equal
    seeds give p = 1 and half of the pairs; 3, 5 against 1, 3: 3.5 of 4 pairs, and 4 of the 6 splits (the two 3s
    swapped too) differ by 2: p = 4/6. A one-sided p, a
    p over splits that drop the observed one, or ties counted whole fails it. Through main: a folder of the batched
    script's runs compares rpo_batched with ppo_batched; figure 5's rpo_laplace is compared with ppo_laplace in a
    file of its own (md and csv, named and headed by its base) beside comparisons.md's against ppo."""
    from benchmarks import plot

    def data_of(finals):  # one episode a run, at its last step
        import pandas as pd

        runs = [{"run": f"T-v0__{m}__{s}__0", "task": "T-v0", "method": m, "seed": s, "total_timesteps": None,
                 "stop_after": None, "state": "finished"}
                for m, values in finals.items() for s in range(1, len(values) + 1)]
        episodes = pd.DataFrame([(r["run"], "T-v0", r["method"], r["seed"], 1000, float(v), 1.0)
                                 for r, v in zip(runs, [v for values in finals.values() for v in values])],
                                columns=["run", "task", "method", "seed", "step", "return", "length"])
        return plot.Data(runs, episodes, pd.DataFrame(columns=["run", "task", "method", "seed", "step", "wall_time"]))

    def runs_of(finals):
        return plot.runs_of(data_of(finals))[0]

    rows = plot.comparison_rows(runs_of({"ppo": [1, 2, 3], "rpo": [4, 5, 6], "same": [1, 2, 3]}))
    assert [(m, d, above, pairs, p) for _, m, _, _, d, above, pairs, p in rows] == [
        ("rpo", 3.0, 9.0, 9, pytest.approx(0.1)), ("same", 0.0, 4.5, 9, 1.0)]
    ((*_, d, above, pairs, p),) = plot.comparison_rows(runs_of({"ppo": [1, 3], "rpo": [3, 5]}))
    assert (d, above, pairs, p) == (2.0, 3.5, 4, pytest.approx(4 / 6))
    # sampled splits (2.7M exist): the observed one counts, so p is never 0
    assert plot.permutation_p(np.arange(12.0), np.arange(12.0) + 100, most=500) == pytest.approx(1 / 501)
    md = plot.write_comparisons(rows, tmp_path)
    assert "| T-v0 | rpo | 3 (3) | +3.00 | 9/9 | 0.100 |" in md and (tmp_path / "comparisons.csv").exists()
    batched = runs_of({"ppo_batched": [1, 2, 3], "rpo_batched": [4, 5, 6]})  # rliable's P(improvement) of it
    md = plot.aggregates(batched, plot.method_order(batched), tmp_path, 200)
    assert "| rpo_batched > ppo_batched | P(improvement) | 1.000 |" in md
    # through main: the batched script's RPO against its PPO, `ppo_batched`, in PPO's and RPO's colours
    def main_on(finals, out):
        monkeypatch.setattr(plot, "load", lambda *args: (data_of(finals), plot.encode(data_of(finals))))
        monkeypatch.setattr(plot, "aggregates", lambda *args: "")
        assert plot.main([str(tmp_path), "--out", str(tmp_path / out)]) == 0
        return sorted(p.name for p in (tmp_path / out).glob("comparisons*"))

    assert main_on({"ppo_batched": [1, 2, 3], "rpo_batched": [4, 5, 6]}, "b") == ["comparisons.csv", "comparisons.md"]
    md = (tmp_path / "b" / "comparisons.md").read_text()
    assert "| T-v0 | rpo_batched | 3 (3) | +3.00 | 9/9 | 0.100 |" in md and "against ppo_batched" in md
    assert plot.colors_of(["ppo_batched", "rpo_batched"]) == {"ppo_batched": plot.COLORS["ppo"],
                                                              "rpo_batched": plot.COLORS["rpo"]}
    # figure 5's distributions: each perturbed one against its own base as well, not only against PPO's Gaussian
    assert main_on({"ppo": [1, 2, 3], "rpo": [2, 3, 4], "ppo_laplace": [7, 8, 9], "rpo_laplace": [4, 5, 6],
                    "ppo_gumbel": [0, 1, 2]}, "d") == ["comparisons-ppo_laplace.csv", "comparisons-ppo_laplace.md",
                                                       "comparisons.csv", "comparisons.md"]  # no rpo_gumbel ran
    md = (tmp_path / "d" / "comparisons-ppo_laplace.md").read_text()
    assert "against ppo_laplace" in md and "| seeds (vs ppo_laplace) |" in md
    assert [line for line in md.splitlines() if line.startswith("| T-v0")] == [
        "| T-v0 | rpo_laplace | 3 (3) | -3.00 | 0/9 | 0.100 |"]
    with open(tmp_path / "d" / "comparisons-ppo_laplace.csv") as f:
        rows = list(csv.DictReader(f))
    assert [(r["method"], r["ppo_laplace_seeds"], r["difference"]) for r in rows] == [("rpo_laplace", "3", "-3.0000")]
    with open(tmp_path / "d" / "comparisons.csv") as f:  # against PPO's Gaussian, every other method
        assert [r["method"] for r in csv.DictReader(f)] == ["ppo_gumbel", "ppo_laplace", "rpo", "rpo_laplace"]
    # and rliable's P(improvement) of each perturbed distribution over its base (every Laplace seed below its base)
    monkeypatch.undo()  # main_on's stand-ins
    dists = runs_of({"ppo": [1, 2, 3], "rpo": [2, 3, 4], "ppo_laplace": [7, 8, 9], "rpo_laplace": [4, 5, 6]})
    md = plot.aggregates(dists, plot.method_order(dists), tmp_path, 200)
    assert "| rpo_laplace > ppo_laplace | P(improvement) | 0.000 |" in md and "| rpo > ppo |" in md
    # rpo over its 3 others, rpo_laplace over ppo_laplace and (every RPO variant) over ppo
    assert md.count("P(improvement)") == 5 and "| rpo_laplace > ppo | P(improvement) |" in md


def test_the_return_at_a_step_is_the_mean_over_its_last_tenth_of_the_seeds_that_reached_it(tmp_path):
    """at_steps: at 1,000 a seed's window is (900, 1000]: seed 1's 10 and 20 (not the 5 at 900, nor the 99 after
    1000) average 15, seed 2's 30 is 30: 22.5 ± 10.61 over 2 seeds, 1 episode the fewest; at 2,000 only seed 1
    reached the step (its window: 99 at 1,950 and 2,000; seed 2 stopped at 1,850, inside the window). A window of
    the whole run so far, a mean over all episodes pooled, a seed that stopped before the step counted, or an edge
    taken the wrong way fails it."""
    from benchmarks import plot

    runs = {("T-v0", "rpo"): {
        1: {"charts/episodic_return": [(900, 5.0), (950, 10.0), (1000, 20.0), (1950, 99.0), (2000, 99.0)]},
        2: {"charts/episodic_return": [(500, 1.0), (990, 30.0), (1850, 7.0)]}}}
    rows = plot.at_steps_rows(runs, [1000, 2000])
    assert [(r[2], r[3], r[6]) for r in rows] == [(1000, 2, 1), (2000, 1, 2)]
    assert rows[0][4:6] == (pytest.approx(22.5), pytest.approx(np.std([15, 30], ddof=1)))
    assert rows[1][4] == pytest.approx(99.0)
    md = plot.write_at_steps(rows, tmp_path)
    assert "| T-v0 | rpo | 1.0k | 22.50 ± 10.61 (2) | 1 |" in md and (tmp_path / "at_steps.csv").exists()
    with pytest.raises(SystemExit) as stop:  # a step of 0 has no window: one line before any run is read
        plot.main([str(tmp_path / "no-runs"), "--at", "0"])
    assert stop.value.code == 2


def write_run(root, task, method, seed, episodes, iterations, status):
    """A run folder as the scripts write it, from hand-made numbers: `episodes` [(step, return, length)] and
    `iterations` [(step, {tag: value})] logged in step order (an iteration's scalars after its episodes) at wall time
    1.7e9 + step / 100 s, and its status.json."""
    from torch.utils.tensorboard import SummaryWriter

    folder = root / f"{task.replace('/', '-')}__{method}__{seed}__1700000000"
    points = [(step, 0, {"charts/episodic_return": r, "charts/episodic_length": n}) for step, r, n in episodes]
    points += [(step, 1, scalars) for step, scalars in iterations]
    writer = SummaryWriter(str(folder))
    for step, _, scalars in sorted(points, key=lambda p: p[:2]):  # stable: episodes of one step in their order
        for tag, value in scalars.items():
            writer.add_scalar(tag, value, step, walltime=1.7e9 + step / 100)
    writer.close()
    (folder / "status.json").write_text(json.dumps(status))
    return folder


def synthetic_folder(root):
    """Runs of ppo, rpo and two alphas on T-v0 and a DeepMind Control task, 2 seeds: iterations of 100 steps to 1,000
    (rpo seed 2 on T-v0 stopped early by --stop-after 550 at 600: status.json as the scripts write it), an episode
    every 70 steps of returns that are not round in float32 and two episodes ending at each multiple of 350; the
    alphas' runs log a tag the others do not."""
    rng = np.random.default_rng(0)
    for t, task in enumerate(["T-v0", "dm_control/cartpole-swingup-v0"]):
        for m, method in enumerate(["ppo", "rpo", "rpo_alpha0.1", "rpo_alpha1"]):
            for seed in (1, 2):
                stopped = (task, method, seed) == ("T-v0", "rpo", 2)
                end = 600 if stopped else 1000
                steps = sorted([*range(70, end + 1, 70), *range(350, end + 1, 350)])
                episodes = [(s, float(rng.normal(100 * m + 10 * seed + s / 10, 7)), 70) for s in steps]
                iterations = [(s, {"losses/entropy": 1.3 - s / 1000 + 0.1 * m, "losses/approx_kl": float(rng.random()),
                                   "charts/learning_rate": 3e-4 * (1 - s / 1000), "charts/SPS": 900 + s,
                                   **({"charts/rpo_alpha": 0.1 * m} if "alpha" in method else {})})
                              for s in range(100, end + 1, 100)]
                status = {"state": "stopped_early" if stopped else "finished", "global_step": end,
                          "total_timesteps": 1000, "stop_after": 550 if stopped else None}
                write_run(root, task, method, seed, episodes, iterations, status)


def test_every_table_is_rebuilt_byte_for_byte_from_the_exported_data_alone(tmp_path):
    """plot.py on event files writes episodes.csv.gz and iterations.csv.gz (the same bytes on a second export); then
    plot.py --data on those, with the event files deleted, writes every table, csv and figure byte for byte the same,
    into another folder and into the data's own. The exported data hold every episode and iteration as logged."""
    from benchmarks import plot

    runs = tmp_path / "runs"
    synthetic_folder(runs)
    reference = tmp_path / "reference.csv"
    reference.write_text("task,method,mean,std,seeds,steps,source\nT-v0,ppo,100,10,10,8000000,Pub\n")
    options = ["--reps", "100", "--at", "500", "1000", "--smooth", "2", "--reference", str(reference),
               "--aggregate-at", "500"]
    for out in ("a", "b"):
        assert plot.main([str(runs), "--out", str(tmp_path / out), *options]) == 0
    one_figure = ["--methods", "ppo", "rpo", "--env-ids", "T-v0", "--reps", "100"]  # of a folder several share
    assert plot.main([str(runs), "--out", str(tmp_path / "ppo-rpo"), *one_figure]) == 0

    def contents(folder):
        return {p.name: p.read_bytes() for p in sorted((tmp_path / folder).iterdir())}

    exported = contents("a")
    assert {"episodes.csv.gz", "iterations.csv.gz", "runs.csv", "table.md", "table.csv", "comparisons.md",
            "coefficients.csv", "at_steps.csv", "aggregates.csv", "returns.png", "aggregates.png",
            "aggregates_at.md", "aggregates_at.png"} <= set(exported)
    assert contents("b") == exported  # two exports: the same bytes
    # gzip's header fixed (no name, mtime 0, OS 255): gzip.compress's OS byte differs between Python versions
    assert {exported[name][:10] for name in plot.DATA_FILES} == {b"\x1f\x8b\x08\x00\x00\x00\x00\x00\x02\xff"}
    # as logged: T-v0 ppo seed 1's episodes, the two at step 350 in their order, and every iteration's scalars
    episodes = pd_read(exported["episodes.csv.gz"])
    assert list(episodes.columns) == ["run", "task", "method", "seed", "step", "return", "length"]
    logged = read_scalars(next(d for d in run_dirs(runs) if d.name.startswith("T-v0__ppo__1__")), wall_time=True)
    mine = episodes[episodes["run"] == "T-v0__ppo__1__1700000000"]
    assert mine["step"].tolist() == [s for s, *_ in logged["charts/episodic_return"]]
    assert mine["return"].tolist() == pytest.approx([v for _, v, _ in logged["charts/episodic_return"]], rel=1e-8)
    iterations = pd_read(exported["iterations.csv.gz"])
    assert list(iterations.columns) == ["run", "task", "method", "seed", "step", "wall_time", "charts/SPS",
                                        "charts/learning_rate", "charts/rpo_alpha", "losses/approx_kl",
                                        "losses/entropy"]
    assert len(iterations) == 15 * 10 + 6 and iterations["wall_time"].tolist()[:2] == [1.7e9 + 1, 1.7e9 + 2]

    shutil.rmtree(runs)
    assert plot.main(["--data", str(tmp_path / "a"), "--out", str(tmp_path / "c"), *options]) == 0
    assert contents("c") == exported
    assert plot.main(["--data", str(tmp_path / "a"), "--out", str(tmp_path / "a"), *options]) == 0
    assert contents("a") == exported
    # one figure of the folder from the whole folder's data: --methods and --env-ids keep only its runs, and their
    # data, as from the events (no column of a tag only other runs logged)
    assert plot.main(["--data", str(tmp_path / "a"), "--out", str(tmp_path / "d"), *one_figure]) == 0
    assert contents("d") == contents("ppo-rpo") != contents("a")
    assert set(pd_read((tmp_path / "d" / "episodes.csv.gz").read_bytes())["method"]) == {"ppo", "rpo"}
    with pytest.raises(SystemExit, match="no data in"):
        plot.main(["--data", str(tmp_path / "nothing"), "--out", str(tmp_path / "e")])


def pd_read(blob):
    import pandas as pd

    return pd.read_csv(io.BytesIO(gzip.decompress(blob)))


def test_the_headline_return_is_the_mean_over_the_last_tenth_of_the_steps_a_run_reached(tmp_path):
    """table.md, table.csv, runs.csv and comparisons.md give each run's mean return over (0.9 X, X], X the last step it
    logged: a finished run's 1,000 (its window (900, 1000]: the episode at 900 out, 1,000 in), and a run stopped by
    --stop-after 550 at 600 ((540, 600]: 540 out; 560 and 600 in), marked "600 of 1k steps"; table.csv keeps the
    mean of the last 10 episodes beside it. A window on the schedule's total, of the stopped run's target, or an edge
    taken the wrong way fails it."""
    from benchmarks import plot

    runs = tmp_path / "runs"
    status = {"state": "finished", "global_step": 1000, "total_timesteps": 1000, "stop_after": None}
    iterations = [(s, {"losses/entropy": 1.0}) for s in range(100, 1001, 100)]
    ppo = [(100 * k, float(k), 10) for k in range(1, 11)]  # returns 1..10 at 100..1000
    write_run(runs, "T-v0", "ppo", 1, ppo, iterations, status)
    write_run(runs, "T-v0", "ppo", 2, [(890, 50.0, 5), (900, 7.0, 5), (950, 4.0, 5), (1000, 6.0, 5)], iterations,
              status)
    rpo = [(480, 3.0, 1), (500, 90.0, 1), (540, 11.0, 1), (560, 20.0, 1), (600, 30.0, 1)]
    write_run(runs, "T-v0", "rpo", 1, rpo, iterations[:6], {**status, "state": "stopped_early", "global_step": 600,
                                                            "stop_after": 550})
    write_run(runs, "T-v0", "rpo", 2, [(950, 40.0, 1), (999, 50.0, 1)], iterations, status)
    out = tmp_path / "out"
    assert plot.main([str(runs), "--out", str(out), "--reps", "50"]) == 0
    with open(out / "runs.csv") as f:
        per_run = {(r["method"], r["seed"]): r for r in csv.DictReader(f)}
    expected = {("ppo", "1"): (10.0, 1, "1000"), ("ppo", "2"): (5.0, 2, "1000"), ("rpo", "1"): (25.0, 2, "600"),
                ("rpo", "2"): (45.0, 2, "1000")}
    assert {k: (float(r["window_return"]), int(r["window_episodes"]), r["last_step"]) for k, r in per_run.items()} \
        == expected
    assert (per_run["rpo", "1"]["state"], per_run["rpo", "1"]["stop_after"]) == ("stopped_early", "550")
    assert float(per_run["ppo", "1"]["final_return"]) == 5.5  # the last 10: all of 1..10
    with open(out / "table.csv") as f:
        table = {r["method"]: r for r in csv.DictReader(f)}
    assert float(table["ppo"]["window_return_mean"]) == 7.5 and float(table["rpo"]["window_return_mean"]) == 35.0
    assert float(table["rpo"]["window_return_std"]) == pytest.approx(np.std([25, 45], ddof=1), abs=1e-4)
    assert float(table["ppo"]["final_return_mean"]) == pytest.approx((5.5 + np.mean([50, 7, 4, 6])) / 2)
    md = (out / "table.md").read_text()
    assert "| T-v0 | 7.50 ± 3.54 (2) | 35.00 ± 14.14 (2; 600 of 1k steps) |" in md and plot.WINDOW in md
    assert "| T-v0 | rpo | 2 (2; 600 of 1k steps) | +27.50 | 4/4 |" in (out / "comparisons.md").read_text()


def saved_figures(monkeypatch):
    """{file name: the Figure} of each figure plot.py saves, to read its artists after it is closed."""
    import matplotlib.figure

    figures, savefig = {}, matplotlib.figure.Figure.savefig

    def record(fig, path, **kwargs):
        figures[Path(path).name] = fig
        return savefig(fig, path, **kwargs)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", record)
    return figures


def test_curves_show_references_at_the_right_edge_clip_bands_and_mark_resumes(tmp_path, monkeypatch):
    """returns.png: a --reference value (at 8M, beyond the 1,000 steps drawn) is a labelled marker at its panel's
    right edge in its method's colour, inside the y-range; a DeepMind Control return band stays in [0, 1000] (a
    task with no known range is not clipped); a run whose iterations' wall times jump marks the step it resumed at;
    the legend, one below the panels, uses the paper's names."""
    import matplotlib.colors
    import pandas as pd

    from benchmarks import plot

    figures = saved_figures(monkeypatch)
    dmc = "dm_control/walker-walk-v0"
    runs = {(task, m): {s: {"charts/episodic_return": [(0, v), (1000, v)]} for s, v in enumerate(values, 1)}
            for task in (dmc, "T-v0") for m, values in {"ppo": [100.0, 300.0], "rpo_anneal": [900.0, 1000.0]}.items()}
    reference = tmp_path / "ref.csv"
    reference.write_text(f"task,method,mean,std,seeds,steps,source\n{dmc},ppo,2500,10,10,8000000,CleanRL\n")
    # 10 s iterations, a 610 s gap before 500 (a resume) and a 50 s one before 800 (a slow iteration, 5x, not one)
    wall = {step: 1.7e9 + step / 10 + 600 * (step >= 500) + 40 * (step >= 800) for step in range(100, 1001, 100)}
    iterations = pd.DataFrame([("r", dmc, "ppo", 2, step, t, 1.0) for step, t in wall.items()],
                              columns=["run", "task", "method", "seed", "step", "wall_time", "losses/entropy"])
    resumes = plot.resume_steps(plot.Data([], pd.DataFrame(), iterations))
    assert resumes == {(dmc, "ppo", 2): [500]}
    plot.plot_curves(runs, "charts/episodic_return", "return", tmp_path / "r.png", 1, None,
                     plot.read_reference(reference), resumes)
    other_ax, dmc_ax = figures["r.png"].axes  # by name: T-v0 first
    marker, = [line for line in dmc_ax.lines if line.get_label() == "PPO: CleanRL, 8.0M final"]
    right_edge = dmc_ax.transAxes.transform((1.0, 0.0))[0]  # in pixels, wherever the x-axis ends
    assert list(marker.get_xdata()) == [0.92, 1.0] and marker.get_transform().transform((1.0, 0.0))[0] == right_edge
    assert list(marker.get_ydata()) == [1000.0, 1000.0]  # 2,500 clipped to the task's range
    assert matplotlib.colors.to_rgba(marker.get_color()) == matplotlib.colors.to_rgba(plot.COLORS["ppo"])
    assert dmc_ax.get_ylim()[1] >= 1000 and dmc_ax.get_xlim() == (0, 1000)
    assert not [line for line in other_ax.lines if "final" in line.get_label()]  # T-v0 has no reference
    band_tops = [collection.get_paths()[0].vertices[:, 1].max() for collection in dmc_ax.collections]
    assert max(band_tops) == 1000.0  # RPO-Annealing's 950 ± 35.4 cut at 1000
    assert max(c.get_paths()[0].vertices[:, 1].max() for c in other_ax.collections) > 1000  # no range: not cut
    ticks = [line for line in dmc_ax.lines if line.get_marker() == "|"]
    assert [list(t.get_xdata()) for t in ticks] == [[500]]
    assert dmc_ax.get_legend() is None is other_ax.get_legend()  # two panels: one legend, below, covering no curve
    labels = [t.get_text() for t in figures["r.png"].legends[0].get_texts()]
    assert labels == ["PPO, 2 seeds", "RPO-Annealing, 2 seeds", "PPO: CleanRL, 8.0M final",
                      "a run paused or resumed here (a gap in its iterations' wall times)"]
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(figures["r.png"]).draw()  # laid out again as saved
    legend = figures["r.png"].legends[0].get_window_extent()
    assert 0 <= legend.x0 and legend.x1 <= figures["r.png"].bbox.width  # two panels' width holds it whole
    curves = {line.get_label(): line for line in dmc_ax.lines}  # RPO-Annealing: RPO's red, dashed
    assert [(curves[k].get_color(), curves[k].get_linestyle()) for k in labels[:2]] == [("tab:blue", "-"),
                                                                                        ("tab:red", "--")]
    assert plot.ENTROPY_LABEL == "entropy (nats, summed over action dimensions)"


def test_panels_are_sized_for_their_count_and_budgets(tmp_path, monkeypatch):
    """One task: one small panel (the long title wrapped, not widening the canvas); two tasks of different budgets:
    each its own x-range and budget in its title; 48 DeepMind Control tasks: 8 columns x 6 rows titled without
    "dm_control/" and "-v0", one legend for the figure."""
    from benchmarks import plot

    figures = saved_figures(monkeypatch)

    def runs_of(ends):
        return {(task, m): {1: {"charts/episodic_return": [(0, 1.0), (end, 2.0)]}} for task, end in ends.items()
                for m in ("ppo", "rpo")}

    progress = {("T-v0", m, 1): (1000, 8000, "stopped_early") for m in ("ppo", "rpo")}
    plot.plot_curves(runs_of({"T-v0": 1000}), "charts/episodic_return", "return", tmp_path / "one.png", 1, progress)
    from PIL import Image

    width, height = Image.open(tmp_path / "one.png").size
    assert width <= 700 and height <= 600, (width, height)
    plot.plot_curves(runs_of({"A-v0": 2_000_000, "B-v0": 1_000_000}), "charts/episodic_return", "return",
                     tmp_path / "two.png", 1)
    two = figures["two.png"].axes
    assert [ax.get_xlim() for ax in two] == [(0, 2_000_000), (0, 1_000_000)]
    assert [ax.get_title() for ax in two] == ["A-v0 (2.0M steps)", "B-v0 (1.0M steps)"]
    tasks = [f"dm_control/task{i:02d}-v0" for i in range(48)]
    plot.plot_curves(runs_of(dict.fromkeys(tasks, 1000)), "charts/episodic_return", "return", tmp_path / "48.png", 1)
    axes = figures["48.png"].axes
    assert axes[0].get_subplotspec().get_gridspec().get_geometry() == (6, 8)
    assert [ax.get_title() for ax in axes] == [f"task{i:02d}" for i in range(48)]
    assert len(figures["48.png"].legends) == 1 and not any(ax.get_legend() for ax in axes)


def dmc_runs(returns, end=1000):
    """Runs of {method: [per-seed return]} on two DeepMind Control tasks (the second's returns halved), one episode
    at each 100 steps to `end` of the seed's return, and their progress: stopped at `end` of an 8k schedule."""
    tasks = ["dm_control/a-v0", "dm_control/b-v0"]
    runs = {(t, m): {s: {"charts/episodic_return": [(x, v / (1 + i)) for x in range(100, end + 1, 100)]}
                     for s, v in enumerate(values, 1)} for i, t in enumerate(tasks) for m, values in returns.items()}
    progress = {(t, m, s): (end, 8000, "stopped_early") for (t, m), seeds in runs.items() for s in seeds}
    return runs, progress


def test_aggregates_at_steps_are_rliables_of_each_runs_window_there(tmp_path, monkeypatch):
    """--aggregate-at: at each step X, IQM, mean and optimality gap of each run's mean return over (0.9 X, X]
    normalized by 1000 (DeepMind Control), and P(RPO > PPO), with intervals; the same files on a second call; a run
    that did not reach X does not count. The ordinary aggregates have the optimality gap too."""
    import matplotlib.text

    from benchmarks import plot

    figures = saved_figures(monkeypatch)
    runs, progress = dmc_runs({"ppo": [200.0, 400.0], "rpo": [600.0, 500.0]})
    # seed 2 of rpo changes after 500: (450, 500] holds 500, (900, 1000] 800
    for task, divisor in (("dm_control/a-v0", 1), ("dm_control/b-v0", 2)):
        runs[task, "rpo"][2]["charts/episodic_return"] = [(x, (500.0 if x <= 500 else 800.0) / divisor)
                                                          for x in range(100, 1001, 100)]
    runs["dm_control/a-v0", "ppo"][3] = {"charts/episodic_return": [(100, 999.0)]}  # did not reach 500
    progress["dm_control/a-v0", "ppo", 3] = (100, 8000, "stopped_early")
    written = []
    for out in ("one", "two"):
        (tmp_path / out).mkdir()
        md = plot.aggregates(runs, ["ppo", "rpo"], tmp_path / out, 200, progress, at=[500, 1000])
        written.append({p.name: p.read_bytes() for p in (tmp_path / out).iterdir()})
    assert written[0] == written[1] and set(written[0]) == {"aggregates_at.md", "aggregates_at.csv",
                                                            "aggregates_at.png"}
    with open(tmp_path / "one" / "aggregates_at.csv") as f:
        rows = {(int(r["step"]), r["method"], r["metric"]): r for r in csv.DictReader(f)}
    scores = {(500, "rpo"): [0.6, 0.5, 0.3, 0.25], (1000, "rpo"): [0.6, 0.8, 0.3, 0.4],
              (500, "ppo"): [0.2, 0.4, 0.1, 0.2]}
    for (step, method), values in scores.items():
        assert float(rows[step, method, "mean"]["estimate"]) == pytest.approx(np.mean(values), abs=1e-4)
        assert float(rows[step, method, "optimality gap"]["estimate"]) == pytest.approx(1 - np.mean(values), abs=1e-4)
        low, high = (float(rows[step, method, "mean"][k]) for k in ("ci95_low", "ci95_high"))
        assert low < np.mean(values) < high
    assert float(rows[500, "rpo > ppo", "P(improvement)"]["estimate"]) == 1.0
    assert "## at 500 steps" in md and "## at 1.0k steps" in md and "(450, 500]" in md
    said = " ".join(t.get_text() for t in figures["aggregates_at.png"].findobj(matplotlib.text.Text))
    assert ("2 tasks; at 500 of 8k steps; each run's mean return over (450, 500]; 2 seeds a task; DeepMind Control "
            "return / 1000") in " ".join(said.split())
    (tmp_path / "plain").mkdir()
    plot.aggregates(runs, ["ppo", "rpo"], tmp_path / "plain", 200, progress)
    assert "| rpo | optimality gap |" in (tmp_path / "plain" / "aggregates.md").read_text()


def test_aggregate_figures_state_their_budget_and_keep_labels_apart(tmp_path, monkeypatch):
    """aggregates.png and improvement.png state budget, seeds and normalization; their x-labels overprint no tick
    label; improvement.png puts every RPO variant against PPO and draws one seed's single comparison on the whole
    [0, 1] axis of a probability."""
    import matplotlib.text

    from benchmarks import plot

    figures = saved_figures(monkeypatch)
    runs, progress = dmc_runs({"ppo": [200.0, 400.0], "rpo_alpha0.01": [300.0, 250.0], "rpo": [600.0, 500.0]})
    plot.aggregates(runs, plot.method_order(runs), tmp_path, 200, progress)
    for name in ("aggregates.png", "improvement.png"):
        fig = figures[name]
        from matplotlib.backends.backend_agg import FigureCanvasAgg

        FigureCanvasAgg(fig).draw()  # laid out again as saved: pyplot's close took its canvas
        renderer = fig.canvas.get_renderer()
        said = " ".join(" ".join(t.get_text() for t in fig.findobj(matplotlib.text.Text)).split())
        assert ("2 tasks; runs reached 1.0k of 8k steps; each run's mean return over the last tenth of its steps; "
                "2 seeds a task; DeepMind Control return / 1000") in said, said
        ticks = [label.get_window_extent(renderer) for ax in fig.axes for label in ax.get_xticklabels()
                 if label.get_text()]
        xlabels = [t for t in fig.findobj(matplotlib.text.Text)
                   if t.get_text() in ("normalized score", "probability of improvement (0.5: neither)")]
        assert ticks and xlabels
        assert not any(x.get_window_extent(renderer).overlaps(tick) for x in xlabels for tick in ticks)
    for ax in figures["aggregates.png"].axes:  # the whole normalized scale, not a span fitted to the estimates
        low, high = ax.get_xlim()
        assert low <= 0 and high >= 1 and high - low < 1.1
    assert "95% stratified-bootstrap interval" in figures["aggregates.png"].get_suptitle()
    improvement, = figures["improvement.png"].axes
    assert [t.get_text() for t in improvement.get_yticklabels()][::-1] == [
        "P(RPO (alpha 0.5) > PPO)", "P(RPO (alpha 0.5) > RPO (alpha 0.01))", "P(RPO (alpha 0.01) > PPO)"]
    one_seed, progress = dmc_runs({"ppo": [200.0], "rpo": [600.0]})
    plot.aggregates(one_seed, ["ppo", "rpo"], tmp_path, 200, progress)
    improvement, = figures["improvement.png"].axes
    low, high = improvement.get_xlim()
    assert low <= 0 and high >= 1 and high - low < 1.1  # not 0.95-1.05 around its one point
    assert "1 seed, no interval" in [t.get_text() for t in improvement.texts]
    assert figures["aggregates.png"].get_suptitle().endswith("one seed a task: no interval")


def test_probability_of_improvement_is_rliables_to_the_bit_and_fast():
    """plot.probability_of_improvement against rliable's (scipy's Mann-Whitney U per task): the same float on score
    matrices with ties, identical columns (rliable's 0.5), unequal run counts, one run and a NaN; and at 48 tasks
    of 2 runs a call 20x faster or more (the bootstrap calls it once a resample)."""
    import time

    from rliable import metrics

    from benchmarks import plot

    rng = np.random.default_rng(0)
    for runs_x, runs_y, tasks in ((3, 3, 5), (2, 4, 7), (1, 1, 6), (10, 3, 48), (2, 2, 48)):
        for _ in range(20):
            x = rng.integers(0, 4, (runs_x, tasks)).astype(float) / 4  # ties within and across
            y = rng.integers(0, 4, (runs_y, tasks)).astype(float) / 4
            if runs_x == runs_y:
                y[:, 0] = x[:, 0]  # rliable's identical-columns branch
            assert plot.probability_of_improvement(x, y) == metrics.probability_of_improvement(x, y)
            continuous = rng.normal(size=(runs_x, tasks)), rng.normal(size=(runs_y, tasks))
            assert plot.probability_of_improvement(*continuous) == metrics.probability_of_improvement(*continuous)
    x, y = rng.normal(size=(3, 4)), rng.normal(size=(3, 4))
    x[1, 2] = np.nan
    assert np.isnan(plot.probability_of_improvement(x, y)) and np.isnan(metrics.probability_of_improvement(x, y))
    x, y = rng.normal(size=(2, 48)), rng.normal(size=(2, 48))
    timings = []
    for func in (metrics.probability_of_improvement, plot.probability_of_improvement):
        start = time.perf_counter()
        for _ in range(50):
            func(x, y)
        timings.append(time.perf_counter() - start)
    assert timings[0] > 20 * timings[1], timings


# Every committed results folder with per-run data, and the options its README's plot.py command was run with
# (from the repository's root, as the README's relative paths are)
REBUILT = {"dmc-48": ["--smooth", "10", "--at", "500000", "1000000", "--aggregate-at", "500000", "1000000",
                      "--reference", "benchmarks/results/dmc-48/cleanrl-8m.csv"]}


@pytest.mark.parametrize("name", sorted(REBUILT))
def test_a_committed_results_folder_is_rebuilt_from_its_own_data(name, tmp_path, monkeypatch):
    """plot.py --data on the committed folder, with the options its README gives, writes every table and csv byte
    for byte as committed, the data's CSVs the same (their deflate bytes are zlib's, which may differ between
    builds), and the same figures: byte for byte under the matplotlib that drew them (its version is in each PNG),
    else the same set. Its README's command has those options. Every folder holding per-run data is one REBUILT
    names."""
    import matplotlib

    from benchmarks import plot

    results = ROOT / "benchmarks" / "results"
    assert sorted(p.parent.name for p in results.glob("*/episodes.csv.gz")) == sorted(REBUILT)
    folder = results / name
    options = REBUILT[name]
    readme = " ".join((folder / "README.md").read_text().replace("\\\n", " ").split())  # a command's lines joined
    assert f"python benchmarks/plot.py --data benchmarks/results/{name} --out " in readme
    assert " ".join(options) in readme
    monkeypatch.chdir(ROOT)
    assert plot.main(["--data", f"benchmarks/results/{name}", "--out", str(tmp_path), *options]) == 0
    committed = {p.name: p.read_bytes() for p in folder.iterdir() if plot.is_plot_output(p.name)}
    rebuilt = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    assert set(rebuilt) == set(committed)
    assert {"table.md", "table.csv", "aggregates.csv", "aggregates_at.csv", "at_steps.csv"} <= set(committed)

    def readable(name, blob):
        return gzip.decompress(blob) if name.endswith(".gz") else blob

    drawn_here = f"Matplotlib version{matplotlib.__version__},".encode()
    same = {n for n in committed if not n.endswith(".png") or drawn_here in committed[n]}
    assert {committed[n][:10] for n in plot.DATA_FILES} == {b"\x1f\x8b\x08\x00\x00\x00\x00\x00\x02\xff"}
    assert {n: readable(n, rebuilt[n]) for n in same} == {n: readable(n, committed[n]) for n in same}


def test_a_shared_legend_gives_the_range_of_the_tasks_stops_and_fits_its_figure(tmp_path, monkeypatch):
    """20 tasks (a grid), each stopped at its own step: the shared legend says each method's range of stops
    ("1.0k to 2.9k of 8k steps"), not the 20 notes, and lies inside the figure; a label too long for one column is
    wrapped to the figure's width."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    from benchmarks import plot

    figures = saved_figures(monkeypatch)
    tasks = [f"dm_control/t{i:02d}-v0" for i in range(20)]
    runs = {(t, m): {1: {"charts/episodic_return": [(0, 1.0), (1000 + 100 * i, 2.0)]}}
            for i, t in enumerate(tasks) for m in ("ppo", "rpo")}
    progress = {(t, m, 1): (1000 + 100 * i, 8000, "stopped_early") for i, t in enumerate(tasks) for m in ("ppo", "rpo")}
    plot.plot_curves(runs, "charts/episodic_return", "return", tmp_path / "r.png", 1, progress)
    fig = figures["r.png"]
    FigureCanvasAgg(fig).draw()
    legend = fig.legends[0]
    assert [t.get_text() for t in legend.get_texts()] == ["PPO, 1 seed; 1.0k to 2.9k of 8k steps",
                                                         "RPO (alpha 0.5), 1 seed; 1.0k to 2.9k of 8k steps"]
    box = legend.get_window_extent()
    assert 0 <= box.x0 and box.x1 <= fig.bbox.width
    assert plot.stopped_range(progress, tasks[:1], "ppo") == plot.stopped_note(progress, tasks[0], "ppo") == (
        "1.0k of 8k steps")

    plt = plot.pyplot()
    small = plt.figure(figsize=(3, 2))
    line, = small.add_subplot().plot([0, 1])
    wrapped = plot.fit_legend(small, [line], ["a label far longer than a three-inch figure is wide " * 3])
    FigureCanvasAgg(small).draw()
    assert "\n" in wrapped.get_texts()[0].get_text() and wrapped.get_window_extent().width <= small.bbox.width
    plt.close(small)
