"""Turn a folder of runs into the paper's figures and tables.

    python benchmarks/plot.py runs --out figures [--smooth 10]

Reads the TensorBoard event files under RUNS (tensorboard's own reader), one run per folder named
as the scripts name them, `<env>__<method>__<seed>__<unix time>` (the method is the run's exp_name;
`benchmarks/sweep.py` sets it to the method's label). A (task, method, seed) found more than once
(a job rerun from scratch) counts once: the run that got furthest. Writes into OUT:
- `returns.png`, `entropy.png`: `charts/episodic_return` and `losses/entropy` against timesteps, one
  panel per task, mean over seeds with a band of one sample standard deviation (ddof 1, as the table's),
  each method in a fixed colour, and a sweep's coefficients (`..._ent<c>`, `..._alpha<a>`) in colours
  ordered by value;
- `table.md`, `table.csv`: the final return per task and method, Table-3 style (see FINAL), and
  `runs.csv`: each run's final return and last step;
- `aggregates.md`, `aggregates.csv`, `aggregates.png`, `improvement.png`: rliable's IQM and mean of
  normalized scores with 95% stratified-bootstrap intervals, and the probability that RPO improves on
  each other method (needs the `benchmarks` extra's rliable).
"""

import argparse
import csv
import re
import sys
import warnings
import zlib
from collections import defaultdict
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from benchmarks.common import read_scalars, run_dirs  # noqa: E402

LAST_EPISODES = 10
FINAL = f"final return: the mean of the last {LAST_EPISODES} training episodes of each run; mean ± std over seeds (n)"
# fixed colours: a method looks the same in every figure; others get one from their name
COLORS = {"ppo": "tab:blue", "rpo": "tab:red", "rad": "tab:green", "drac": "tab:purple", "rpo_anneal": "tab:orange"}
PALETTE = ["tab:pink", "tab:olive", "tab:cyan", "gold", "navy", "teal", "crimson", "indigo", "sienna", "lime"]
# a sweep's coefficients, `<base>_ent<c>` (the entropy sweep's runs) and `<base>_alpha<a>` (the alpha preset's),
# in one colormap each, ordered by value; neither holds PPO's blue or RPO's red
FAMILY = re.compile(r"^(?P<base>.+)_(?P<kind>ent|alpha)(?P<value>\d[\d.e+-]*)$")
FAMILY_COLORMAPS = {"ent": "viridis", "alpha": "plasma"}
RPO = "rpo"  # the method the probability of improvement is about


def coefficient(method):
    """(family, value) of a method named after a coefficient of a sweep, or None."""
    match = FAMILY.match(method)
    if match is None:
        return None
    try:
        return f"{match['base']}_{match['kind']}", float(match["value"])
    except ValueError:
        return None


def colors_of(methods):
    """{method: colour}: the fixed colours, a sweep's coefficients ordered along its colormap from low to high (so
    that 0.001 to 1000 read as a gradient), the rest a colour from their name."""
    import matplotlib

    colors, families = {}, {}
    for method in methods:
        if method in COLORS or coefficient(method) is None:
            colors[method] = COLORS.get(method, PALETTE[zlib.crc32(method.encode()) % len(PALETTE)])
        else:
            families.setdefault(coefficient(method)[0], []).append(method)
    for family, members in families.items():
        cmap = matplotlib.colormaps[FAMILY_COLORMAPS[family.rsplit("_", 1)[1]]]
        members.sort(key=lambda m: coefficient(m)[1])
        for i, method in enumerate(members):  # the colormap's last tenth is too pale to read on white
            colors[method] = cmap(0.9 * i / max(1, len(members) - 1))
    return colors


def task_id(env_slug):
    """The env id back from the run folder's name (the scripts replace '/' with '-')."""
    return "dm_control/" + env_slug[len("dm_control-"):] if env_slug.startswith("dm_control-") else env_slug


def load_runs(root):
    """{(task, method): {seed: scalars}}, with one run per seed."""
    found = {}
    for run_dir in run_dirs(root):
        parts = run_dir.name.split("__")
        if len(parts) != 4 or not parts[2].isdigit():
            print(f"[plot] skipped {run_dir}: not named <env>__<method>__<seed>__<time>", file=sys.stderr)
            continue
        scalars = read_scalars(run_dir)
        key = (task_id(parts[0]), parts[1], int(parts[2]))
        if key not in found or last_step(scalars) > found[key][0]:
            found[key] = (last_step(scalars), scalars)
    runs = defaultdict(dict)
    for (task, method, seed), (_, scalars) in sorted(found.items()):
        runs[task, method][seed] = scalars
    return runs


def last_step(scalars):
    return max((points[-1][0] for points in scalars.values() if points), default=-1)


def pyplot():
    """matplotlib's pyplot, drawing to files only."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def method_order(runs):
    """RPO last (drawn on top), PPO first, the rest by name, a sweep's coefficients by value."""
    def key(m):
        family, value = coefficient(m) or (m, 0.0)
        return m == RPO, m != "ppo", family, value, m

    return sorted({m for _, m in runs}, key=key)


def final_return(scalars):
    returns = [v for _, v in scalars.get("charts/episodic_return", [])]
    return float(np.mean(returns[-LAST_EPISODES:])) if returns else np.nan


def smoothed_curve(points, smooth, grid):
    """A run's (step, value) points, as a running mean over `smooth` points, on the step grid."""
    steps, values = np.array([p[0] for p in points], float), np.array([p[1] for p in points], float)
    if smooth > 1 and len(values) >= smooth:
        values = np.convolve(values, np.ones(smooth) / smooth, mode="valid")
        steps = steps[smooth - 1:]
    return np.interp(grid, steps, values, left=np.nan, right=np.nan)


def steps_label(x, _=None):
    return f"{x / 1e6:g}M" if abs(x) >= 1e6 else f"{x / 1e3:g}k" if x else "0"


def plot_curves(runs, tag, ylabel, path, smooth):
    import matplotlib.ticker

    plt = pyplot()
    tasks = sorted({t for t, _ in runs})
    cols = min(4, len(tasks))
    rows = -(-len(tasks) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.2 * rows), squeeze=False)
    colors = colors_of(method_order(runs))
    for ax, task in zip(axes.flat, tasks):
        for method in method_order(runs):
            seeds = runs.get((task, method), {})
            curves = [s[tag] for s in seeds.values() if s.get(tag)]
            if not curves:
                continue
            grid = np.linspace(min(c[0][0] for c in curves), max(c[-1][0] for c in curves), 200)
            values = np.array([smoothed_curve(c, smooth, grid) for c in curves])
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # steps no seed (or only one) has reached: nan
                mean, std = np.nanmean(values, 0), np.nanstd(values, 0, ddof=1)  # the sample std, as the table's
            ax.plot(grid, mean, color=colors[method], label=f"{method} ({len(curves)})", lw=1.5)
            ax.fill_between(grid, mean - std, mean + std, color=colors[method], alpha=0.2, lw=0)
        ax.xaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(steps_label))
        ax.set_title(task, fontsize=10)
        ax.set_xlabel("timesteps")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    for ax in axes.flat[len(tasks):]:
        ax.axis("off")
    title = "mean over seeds (n) ± one sample std (ddof 1)" + (f", running mean of {smooth}" if smooth > 1 else "")
    fig.suptitle(f"{ylabel}:{' ' if cols > 1 else chr(10)}{title}", fontsize=12 if cols > 1 else 9)  # one panel: 2 lines
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def final_table(runs):
    """[(task, method, n, mean, std)] of the final returns; std over seeds with ddof=1 (0 for one seed)."""
    rows = []
    for (task, method), seeds in sorted(runs.items()):
        finals = np.array([final_return(s) for s in seeds.values()])
        finals = finals[np.isfinite(finals)]
        if len(finals):
            rows.append((task, method, len(finals), finals.mean(), finals.std(ddof=1) if len(finals) > 1 else 0.0))
    return rows


def write_runs(runs, out):
    """runs.csv: one line per run, what the table is made of."""
    with open(out / "runs.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["task", "method", "seed", "final_return", "episodes", "last_step"])
        for (task, method), seeds in sorted(runs.items()):
            for seed, scalars in sorted(seeds.items()):
                writer.writerow([task, method, seed, f"{final_return(scalars):.4f}",
                                 len(scalars.get("charts/episodic_return", [])), last_step(scalars)])


def write_table(rows, methods, out):
    tasks = sorted({r[0] for r in rows})
    cell = {(r[0], r[1]): f"{r[3]:.2f} ± {r[4]:.2f} ({r[2]})" for r in rows}
    lines = [f"_{FINAL}_", "", "| task | " + " | ".join(methods) + " |", "|" + "---|" * (len(methods) + 1)]
    lines += [f"| {t} | " + " | ".join(cell.get((t, m), "–") for m in methods) + " |" for t in tasks]
    (out / "table.md").write_text("\n".join(lines) + "\n")
    with open(out / "table.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["task", "method", "seeds", "final_return_mean", "final_return_std"])
        writer.writerows([(t, m, n, f"{mean:.4f}", f"{std:.4f}") for t, m, n, mean, std in rows])
    return "\n".join(lines)


def normalized_scores(runs, methods):
    """{method: (runs x tasks) array} of normalized final returns, the tasks every method ran, each method's
    run count cut to its smallest over those tasks; and a sentence saying how they were normalized."""
    tasks = sorted(t for t in {t for t, _ in runs} if all((t, m) in runs for m in methods))
    finals = {(t, m): np.array([final_return(s) for _, s in sorted(runs[t, m].items())]) for t in tasks for m in methods}
    scores = {}
    for t in tasks:
        if t.startswith("dm_control/"):  # DeepMind Control returns lie in [0, 1000]
            low, high = 0.0, 1000.0
        else:  # min-max over every run of every method in the table
            pooled = np.concatenate([finals[t, m] for m in methods])
            low, high = pooled.min(), pooled.max()
        for m in methods:
            scores[t, m] = (finals[t, m] - low) / (high - low if high > low else 1.0)
    matrices = {}
    for m in methods:
        n = min(len(scores[t, m]) for t in tasks)
        matrices[m] = np.stack([scores[t, m][:n] for t in tasks], axis=1)
    how = ("normalized scores: DeepMind Control returns / 1000; other tasks min-max normalized against every run of "
           f"the methods in the table; tasks: {', '.join(tasks)}")
    return matrices, tasks, how


def aggregates(runs, methods, out, reps):
    try:
        from rliable import library as rly
        from rliable import metrics, plot_utils
    except ImportError as e:
        print(f"[plot] no aggregates: rliable is missing ({e}); fix: pip install -e '.[benchmarks]'", file=sys.stderr)
        return None
    plt = pyplot()
    matrices, tasks, how = normalized_scores(runs, methods)
    if not tasks:
        print("[plot] no aggregates: no task was run by every method", file=sys.stderr)
        return None
    rng = np.random.RandomState(0)  # the same intervals on every run of plot.py
    warnings.filterwarnings("ignore", "random_state is deprecated", FutureWarning)  # arch's, inside rliable

    def iqm_and_mean(scores):
        return np.array([metrics.aggregate_iqm(scores), metrics.aggregate_mean(scores)])

    point, interval = rly.get_interval_estimates(matrices, iqm_and_mean, reps=reps, random_state=rng)
    rows = [(m, name, point[m][i], interval[m][0][i], interval[m][1][i])
            for m in methods for i, name in enumerate(["IQM", "mean"])]
    pairs = {f"{RPO},{m}": (matrices[RPO], matrices[m]) for m in methods if m != RPO} if RPO in methods else {}
    if pairs:
        p_point, p_interval = rly.get_interval_estimates(pairs, metrics.probability_of_improvement, reps=reps,
                                                         random_state=rng)
        rows += [(pair.replace(",", " > "), "P(improvement)", float(p_point[pair]), *p_interval[pair].reshape(2))
                 for pair in pairs]
    with open(out / "aggregates.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["method", "metric", "estimate", "ci95_low", "ci95_high"])
        writer.writerows([(m, k, f"{v:.4f}", f"{lo:.4f}", f"{hi:.4f}") for m, k, v, lo, hi in rows])
    runs_per = ", ".join(f"{m} {matrices[m].shape[0]}" for m in methods)
    lines = [f"_{how}; runs per method: {runs_per}; 95% stratified-bootstrap intervals ({reps} resamples)_", "",
             "| method | metric | estimate | 95% interval |", "|---|---|---|---|"]
    lines += [f"| {m} | {k} | {v:.3f} | [{lo:.3f}, {hi:.3f}] |" for m, k, v, lo, hi in rows]
    (out / "aggregates.md").write_text("\n".join(lines) + "\n")

    fig, _ = plot_utils.plot_interval_estimates(point, interval, metric_names=["IQM", "Mean"], algorithms=methods,
                                                colors=colors_of(methods), xlabel="normalized score",
                                                subfigure_width=4.0, xlabel_y_coordinate=-0.3)
    fig.savefig(out / "aggregates.png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    if pairs:
        ax = plot_utils.plot_probability_of_improvement(p_point, p_interval, figsize=(4, 0.6 + 0.5 * len(pairs)))
        ax.figure.savefig(out / "improvement.png", dpi=110, bbox_inches="tight")
        plt.close(ax.figure)
    return "\n".join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("runs", help="the folder of runs (a sweep's --out)")
    parser.add_argument("--out", default="figures", help="the folder for the figures and tables")
    parser.add_argument("--smooth", type=int, default=1, help="running mean over this many points of each run")
    parser.add_argument("--reps", type=int, default=10000, help="bootstrap resamples of the aggregates")
    args = parser.parse_args(argv)
    runs = load_runs(args.runs)
    if not runs:
        sys.exit(f"error: no runs (TensorBoard event files) under {args.runs}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    methods = method_order(runs)
    plot_curves(runs, "charts/episodic_return", "episodic return", out / "returns.png", args.smooth)
    plot_curves(runs, "losses/entropy", "policy entropy", out / "entropy.png", args.smooth)
    print(write_table(final_table(runs), methods, out))
    write_runs(runs, out)
    summary = aggregates(runs, methods, out, args.reps)
    if summary:
        print()
        print(summary)
    print(f"\n[plot] wrote {', '.join(sorted(p.name for p in out.iterdir()))} to {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
