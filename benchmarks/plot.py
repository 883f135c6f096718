"""Turn a folder of runs into the paper's figures and tables, and the per-run data they are computed from.

    python benchmarks/plot.py RUNS --out OUT [--smooth 10] [--env-ids ...] [--methods ...] [--reference CSV] [--at X]
                              [--aggregate-at X ...]
    python benchmarks/plot.py --data OUT --out OUT2 [the same options]   # the same outputs, from OUT's data alone

Reads the TensorBoard event files under RUNS (tensorboard's own reader), one run per folder named
as the scripts name them, `<env>__<method>__<seed>__<unix time>` (the method is the run's exp_name;
`benchmarks/sweep.py` sets it to the method's label). A (task, method, seed) found more than once
(a job rerun from scratch) counts once: the run that got furthest. Every output is computed from the data it
writes into OUT, and `--data OUT` (with no event files) rebuilds them byte for byte, figures included: events ->
the data's tables -> their files' bytes -> the same tables -> every output, so the two ways cannot disagree. The
data:
- `episodes.csv.gz`: every logged episode of every run (`charts/episodic_return`, `charts/episodic_length`),
  columns run (the folder's name), task, method, seed, step, return, length, each run's in the order logged;
- `iterations.csv.gz`: each run's per-iteration scalars, columns run, task, method, seed, step, wall_time (seconds
  since 1970, to the ms: training rates can be recomputed) and one a tag the run logged (`losses/entropy`,
  `losses/approx_kl`, `losses/clipfrac`, `charts/learning_rate`, `charts/rpo_alpha`, `charts/SPS`, ...);
- `runs.csv`'s first columns: run, task, method, seed and status.json's total_timesteps, stop_after and state.
Values are float32 as TensorBoard stores them, written `%.9g`; rows sorted by task, method, seed, step; gzip with
a fixed header (gzip_bytes), so a rebuild writes the same bytes (with the same zlib: another build's deflate may
differ, never the CSV inside). Writes into OUT besides:
- `returns.png`, `entropy.png`: `charts/episodic_return` and `losses/entropy` (nats, summed over action
  dimensions) against timesteps, one panel per task, each its own x-range (0 to the furthest step its runs
  reached, said in its title when panels differ), mean over seeds with a band of one sample standard deviation
  (ddof 1, as the table's; a return band clipped to the task's range in RETURN_RANGES: DeepMind Control [0, 1000],
  IsaacGym Cartpole [0, 500]). Legends use the paper's names (`display_name`: "RPO (alpha 0.5)", "RPO-Annealing",
  "PPO + Laplace"); a method family keeps one colour (PPO's blue, RPO's red) and its variants a line style, a
  sweep's coefficients (`..._ent<c>`, `..._alpha<a>`) take colours ordered by value. With `--reference`, each
  published final return of a method drawn is a short band (mean ± std) with a marker at its panel's right edge,
  "PPO: CleanRL, 8.0M final" in the legend. A tick at a panel's bottom marks where a run paused or resumed (an
  iteration's wall time RESUME_GAP times its run's median and at least RESUME_SECONDS). One or two tasks get panels
  of their own size; more than GRID_TASKS a grid of GRID_COLUMNS small panels titled without "dm_control/" and
  "-v0"; more than one task (or more than six methods), one legend below the panels;
- `table.md`, `table.csv`: the return per task and method, Table-3 style: each run's mean episodic return over the
  last tenth of its steps, (0.9 X, X], X the step the run reached (its last logged step of any tag: its last
  iteration's), mean ± std over seeds (see WINDOW; a run with no episode there counts for none); table.csv also the
  final return, the mean of each run's last 10 episodes (see FINAL). `runs.csv`: each run's return (and the
  episodes it is the mean of), final return, final entropy, the step it reached (X, `last_step`), the schedule's
  total (`--total-timesteps`), `--stop-after` and its state (status.json's: finished, stopped_early, ...).
  Runs stopped before their schedule's end (`--stop-after`, or interrupted) are said to be, e.g. "1.0M of
  8M steps", in the table, the legends, the coefficient outputs and the aggregates: never shown as finished
  shorter runs;
- `coefficients.png`, `coefficients.md`, `coefficients.csv`, when the runs hold a sweep of two or more
  coefficients (`rpo_alpha<a>`, `..._ent<c>`): the table's return and final entropy against the coefficient on
  a log axis, mean ± sample std over seeds, PPO and RPO at their defaults as dashed lines;
- `comparisons.md`, `comparisons.csv`, when PPO ran (`ppo`; in a folder of the batched script's runs
  alone, `ppo_batched`): each other method against it on each task, by the table's return: the difference of
  the means, the share of seed pairs the method wins and an exact permutation test's p-value;
- `comparisons-ppo_<dist>.md`, `.csv`, for each `ppo_<dist>` with its `rpo_<dist>` (figure 5's Laplace and
  Gumbel): the perturbed distribution against its own base, the same way;
- `aggregates.md`, `aggregates.csv`, `aggregates.png`, `improvement.png`: rliable's IQM, mean and optimality gap
  of normalized scores of the table's return (a task of RETURN_RANGES by its range, DeepMind Control's / 1000;
  others min-max over every run) with 95% stratified-bootstrap intervals (seeded: the same every run), and the
  probability that RPO improves on each other method, each other RPO variant on PPO and each `rpo_<dist>` on its
  `ppo_<dist>` (needs the `benchmarks` extra's rliable; a line on stderr for each bootstrap, a progress bar on a
  terminal). Each figure states its budget ("runs reached 1.0M of 8M steps"), seeds and normalization;
  improvement.png's axis is always [0, 1];
- `at_steps.md`, `at_steps.csv`, with `--at X ...`: the same statistic at each step X, over the seeds that reached it;
- `aggregates_at.md`, `aggregates_at.csv`, `aggregates_at.png`, with `--aggregate-at X ...`: the aggregates of each
  run's return at each step X (its mean over (0.9 X, X], of the runs that reached X), a section and a row of
  panels per step.
With `--reference FILE`, a CSV of published final returns (columns task, method, mean, std, seeds, steps,
source), table.md gets a column for each method, source and step count of it, `method: source, steps`, right after
the method's own (several rows of one task there: one cell, " / " between them).
"""

import argparse
import csv
import json
import re
import struct
import sys
import textwrap
import warnings
import zlib
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from benchmarks.common import read_scalars, run_dirs  # noqa: E402
from benchmarks.sweep import ALPHAS, ENT_COEFS  # noqa: E402

LAST_EPISODES = 10
RUN_WINDOW = ("return: each run's mean logged episodic return over the last tenth of its steps, (0.9 X, X], X the "
              "step the run reached (its last logged step, runs.csv's last_step)")
WINDOW = f"{RUN_WINDOW}; mean ± std over seeds (n)"
FINAL = f"final return: the mean of the last {LAST_EPISODES} logged episodic returns of each run (one an episode)"
# one colour a method family, the same in every figure; a family's variants (figure 4's annealing, figure 5's
# distributions) keep it and differ by line style; the batched script's PPO and RPO are PPO and RPO
COLORS = {"ppo": "tab:blue", "rpo": "tab:red", "rad": "tab:green", "drac": "tab:purple"}
VARIANT_STYLES = {"": "-", "normal": "-", "batched": "-", "anneal": "--", "laplace": ":", "gumbel": "-."}
# the legends' words, the paper's; `<base>_alpha<a>` and `..._ent<c>` are named in `display_name`
NAMES = {"ppo": "PPO", "rpo": "RPO (alpha 0.5)", "rad": "RAD", "drac": "DrAC", "rpo_anneal": "RPO-Annealing",
         "ppo_batched": "PPO", "rpo_batched": "RPO", "ppo_normal": "PPO (Gaussian)", "rpo_normal": "RPO (Gaussian)",
         "ppo_laplace": "PPO + Laplace", "rpo_laplace": "RPO + Laplace", "ppo_gumbel": "PPO + Gumbel",
         "rpo_gumbel": "RPO + Gumbel"}
PALETTE = ["tab:pink", "tab:olive", "tab:cyan", "gold", "navy", "teal", "crimson", "indigo", "sienna", "lime"]
# a sweep's coefficients, `<base>_ent<c>` (the entropy sweep's runs) and `<base>_alpha<a>` (the alpha preset's),
# in one colormap each, ordered by value, the paper's values evenly spaced (others in between, on a log scale);
# neither colormap holds PPO's blue or RPO's red
FAMILY = re.compile(r"^(?P<base>.+)_(?P<kind>ent|alpha)(?P<value>\d[\d.e+-]*)$")
FAMILY_COLORMAPS = {"ent": ("viridis", ENT_COEFS), "alpha": ("plasma", ALPHAS)}
RPO = "rpo"  # the method the probability of improvement is about


def ppo_and_rpo(methods):
    """The folder's PPO and RPO: the scripts' `ppo` and `rpo`, or, where neither ran, the batched script's."""
    return ("ppo", RPO) if "ppo" in methods or RPO in methods else ("ppo_batched", "rpo_batched")


def perturbed_pairs(methods):
    """Figure 5's pairs: (base, perturbed) for each `ppo_<dist>` that ran beside its `rpo_<dist>`."""
    return [(m, "rpo_" + m[4:]) for m in sorted(methods) if m.startswith("ppo_") and "rpo_" + m[4:] in methods]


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
    """{method: colour}: its family's (`variant`); a sweep's coefficients along its colormap from low to high, at the
    same place in every figure (so that 0.001 to 1000 read as a gradient); the rest a colour from their name, the
    next free one of the palette where an earlier method of the figure has it."""
    import matplotlib

    colors = {}
    for method in methods:
        if variant(method):
            colors[method] = COLORS[variant(method)[0]]
            continue
        if coefficient(method) is None:
            start = zlib.crc32(method.encode())
            taken = set(colors.values()) | {COLORS[variant(m)[0]] for m in methods if variant(m)}
            free = [PALETTE[(start + i) % len(PALETTE)] for i in range(len(PALETTE))]
            colors[method] = next((c for c in free if c not in taken), free[0])
            continue
        family, value = coefficient(method)
        name, known = FAMILY_COLORMAPS[family.rsplit("_", 1)[1]]
        smallest = min(k for k in known if k > 0)

        def log(v):  # 0 a decade below the smallest nonzero value
            return np.log10(v) if v > 0 else np.log10(smallest) - 1

        # the colormap's last tenth is too pale to read on white
        place = np.interp(log(value), [log(k) for k in known], np.linspace(0, 0.9, len(known)))
        colors[method] = matplotlib.colormaps[name](place)
    return colors


def variant(method):
    """(family, variant) of a method of a fixed family (`ppo` ("ppo", ""), `rpo_laplace` ("rpo", "laplace")), or
    None."""
    family, _, kind = method.partition("_")
    return (family, kind) if family in COLORS and kind in VARIANT_STYLES else None


def line_style(method):
    """A family's variants' line styles (VARIANT_STYLES); solid for every other method."""
    return VARIANT_STYLES[variant(method)[1]] if variant(method) else "-"


def display_name(method):
    """The method in the paper's words (NAMES): `rpo_alpha0.01` "RPO (alpha 0.01)", `ppo_ent0.01` "PPO (entropy
    0.01)"; a name it does not know as it is."""
    if method in NAMES:
        return NAMES[method]
    if (found := coefficient(method)) is None:
        return method
    family, value = found
    base, kind = family.rsplit("_", 1)  # ppo_entropy_sweep_ent<c>: the entropy sweep's PPO
    name = next((NAMES[f] for f in ("ppo", "rad", "drac") if base.startswith(f)), "RPO" if "rpo" in base else base)
    return f"{name} ({'alpha' if kind == 'alpha' else 'entropy'} {value:g})"


def task_id(env_slug):
    """The env id back from the run folder's name (the scripts replace '/' with '-')."""
    return "dm_control/" + env_slug[len("dm_control-"):] if env_slug.startswith("dm_control-") else env_slug


# The per-run data every output is computed from, written into OUT and read back by --data. Events and data go the
# same way: events -> Data -> the files' bytes -> Data -> runs -> every output, so the two cannot disagree.
EPISODE_TAGS = {"charts/episodic_return": "return", "charts/episodic_length": "length"}  # one point an episode
# runs.csv's first columns: the run's folder name, its ids and its status.json's
RUN_COLUMNS = ["run", "task", "method", "seed", "total_timesteps", "stop_after", "state"]
DATA_FILES = ("episodes.csv.gz", "iterations.csv.gz")
EPISODE_COLUMNS = ["run", "task", "method", "seed", "step", "return", "length"]
ITERATION_COLUMNS = ["run", "task", "method", "seed", "step", "wall_time"]  # then one column a tag
# %.9g keeps every float32 TensorBoard stores; wall times (seconds since 1970) to the millisecond
FORMATS = {"wall_time": "%.3f"}
FLOAT_FORMAT = "%.9g"


@dataclass
class Data:
    """A folder of runs as plain tables: `runs`, one dict a run (RUN_COLUMNS: its folder's name, task, method, seed,
    and status.json's total_timesteps, stop_after and state); `episodes` (run, task, method, seed, step, return,
    length: every logged episode, each run's in the order logged); `iterations` (run, task, method, seed, step,
    wall_time and a column for every other tag, `losses/entropy`, `charts/SPS`, ...: a row for each step a run
    logged them at, empty where a tag was not logged or logged NaN)."""
    runs: list
    episodes: "pd.DataFrame"
    iterations: "pd.DataFrame"


def read_events(root, env_ids=None, methods=None):
    """The Data of the run folders under root, one run a (task, method, seed): the one that got furthest; only of
    `env_ids` and `methods` when given."""
    import pandas as pd

    found = {}
    for run_dir in run_dirs(root):
        parts = run_dir.name.split("__")
        if len(parts) != 4 or not parts[2].isdigit():
            print(f"[plot] skipped {run_dir}: not named <env>__<method>__<seed>__<time>", file=sys.stderr)
            continue
        if env_ids and task_id(parts[0]) not in env_ids or methods and parts[1] not in methods:
            continue
        scalars = read_scalars(run_dir, wall_time=True)
        key = (task_id(parts[0]), parts[1], int(parts[2]))
        if key not in found or last_step(scalars) > found[key][0]:
            found[key] = (last_step(scalars), run_dir.name, scalars, status_of(run_dir))
    runs, episodes, iterations = [], [], []
    for (task, method, seed), (_, name, scalars, status) in sorted(found.items()):
        ids = {"run": name, "task": task, "method": method, "seed": seed}
        runs.append({**ids, **{k: status.get(k) for k in ("total_timesteps", "stop_after")},
                     "state": status.get("state", "")})
        returns, lengths = (scalars.get(tag, []) for tag in EPISODE_TAGS)
        if [p[0] for p in lengths] != [p[0] for p in returns]:  # logged in pairs by every script
            print(f"[plot] {name}: episodic lengths do not pair with its returns; not kept", file=sys.stderr)
            lengths = [(step, np.nan) for step, *_ in returns]
        order = sorted(range(len(returns)), key=lambda i: returns[i][0])  # by step; stable: as logged within one
        episodes += [(*ids.values(), returns[i][0], returns[i][1], lengths[i][1]) for i in order]
        points = pd.DataFrame([(tag, step, value, wall) for tag, points in scalars.items() if tag not in EPISODE_TAGS
                               for step, value, wall in points], columns=["tag", "step", "value", "wall_time"])
        if len(points):
            wide = points.pivot_table(index="step", columns="tag", values="value", aggfunc="last", dropna=False)
            wide.insert(0, "wall_time", points.groupby("step")["wall_time"].min())  # the iteration's first scalar
            iterations.append(wide.reset_index().assign(**ids))
    episodes = pd.DataFrame(episodes, columns=EPISODE_COLUMNS)
    iterations = pd.concat(iterations) if iterations else pd.DataFrame(columns=ITERATION_COLUMNS)
    tags = sorted(c for c in iterations.columns if c not in ITERATION_COLUMNS)
    return Data(runs, episodes, iterations[ITERATION_COLUMNS + tags].reset_index(drop=True))


def encode(data):
    """{file name: bytes} of the data's tables: gzip CSV with fixed float formats, the same bytes every time; a tag
    no run kept has no column (as in the events of those runs alone)."""
    def csv_bytes(frame):
        text = frame.copy()
        for column in text.columns[text.dtypes.map(lambda d: d.kind == "f")]:
            fmt = FORMATS.get(column, FLOAT_FORMAT)
            text[column] = [fmt % v if np.isfinite(v) else "" for v in text[column]]
        return gzip_bytes(text.to_csv(index=False, lineterminator="\n").encode())

    tags = data.iterations.columns[len(ITERATION_COLUMNS):]
    iterations = data.iterations.drop(columns=[t for t in tags if data.iterations[t].isna().all()])
    return dict(zip(DATA_FILES, map(csv_bytes, (data.episodes, iterations))))


def gzip_bytes(raw):
    """raw as a gzip file of a fixed header (no name, mtime 0, OS 255: unknown): gzip.compress's own header differs
    between Python versions (its OS byte is 3 on 3.11, 255 on 3.13)."""
    trailer = struct.pack("<LL", zlib.crc32(raw), len(raw) & 0xFFFFFFFF)
    return b"\x1f\x8b\x08\x00\x00\x00\x00\x00\x02\xff" + zlib.compress(raw, level=9, wbits=-15) + trailer


def decode(files, runs):
    """The Data of encode's files and the runs' dicts."""
    import gzip
    import io

    import pandas as pd

    def frame(blob):
        table = pd.read_csv(io.BytesIO(gzip.decompress(blob)), float_precision="round_trip",
                            dtype={"run": str, "task": str, "method": str})
        for column in table.columns[5:]:  # after run, task, method, seed, step: floats, whichever columns are empty
            table[column] = table[column].astype(float)
        return table

    return Data(runs, *(frame(files[name]) for name in DATA_FILES))


def read_data(folder, env_ids=None, methods=None):
    """The Data a plot.py output folder holds (its DATA_FILES and runs.csv), of `env_ids` and `methods` when given;
    or a one-line exit naming what is missing."""
    folder = Path(folder)
    try:
        files = {name: (folder / name).read_bytes() for name in DATA_FILES}
        with open(folder / "runs.csv", newline="") as f:
            rows = list(csv.DictReader(f))
        if rows and set(RUN_COLUMNS) - set(rows[0]):
            raise ValueError(f"runs.csv lacks {', '.join(sorted(set(RUN_COLUMNS) - set(rows[0])))}")
    except (OSError, ValueError) as e:
        sys.exit(f"error: no data in {folder} ({e}); plot.py RUNS --out {folder} writes it from the event files")
    def value(column, text):
        return text if column in ("run", "task", "method", "state") else int(text) if text else None

    runs = [{k: value(k, r[k]) for k in RUN_COLUMNS} for r in rows]
    data = decode(files, runs)
    keep = [r for r in runs if not (env_ids and r["task"] not in env_ids or methods and r["method"] not in methods)]
    names = {r["run"] for r in keep}
    return Data(keep, *(t[t["run"].isin(names)].reset_index(drop=True) for t in (data.episodes, data.iterations)))


def load(source, from_data=False, env_ids=None, methods=None):
    """The Data of a folder of runs (or, from_data, of a plot.py output folder) as its files hold it, and the files
    ({name: bytes}): the values every output is computed from are those a rebuild from the files reads."""
    data = read_data(source, env_ids, methods) if from_data else read_events(source, env_ids, methods)
    files = encode(data)
    return decode(files, data.runs), files


def runs_of(data):
    """{(task, method): {seed: scalars}}, scalars {tag: [(step, value), ...]} as logged, and {(task, method, seed):
    (the step the run reached, the schedule's total or None, state or "")}."""
    tables = {name: dict(tuple(table.groupby("run", sort=False))) for name, table in
              (("episodes", data.episodes), ("iterations", data.iterations))}
    runs, progress = defaultdict(dict), {}
    tags = {"episodes": {column: tag for tag, column in EPISODE_TAGS.items()},
            "iterations": {tag: tag for tag in data.iterations.columns[len(ITERATION_COLUMNS):]}}
    for r in data.runs:
        scalars = {}
        for name, columns in tags.items():
            table = tables[name].get(r["run"])
            if table is None:
                continue
            for column, tag in columns.items():
                kept = table[table[column].notna()]
                if len(kept):
                    scalars[tag] = list(zip(kept["step"].astype(int).tolist(), kept[column].tolist()))
        runs[r["task"], r["method"]][r["seed"]] = scalars
        progress[r["task"], r["method"], r["seed"]] = (last_step(scalars), r["total_timesteps"], r["state"] or "")
    return runs, progress


def status_of(run_dir):
    """The run's status.json ({} for runs of older scripts)."""
    try:
        return json.loads((run_dir / "status.json").read_text())
    except (OSError, ValueError):
        return {}


def short(steps):
    return f"{steps / 1e6:.1f}M" if steps >= 1e6 else f"{steps / 1e3:.1f}k" if steps >= 1e3 else f"{steps:g}"


def stopped_note(progress, task, method):
    """"1.0M of 8M steps" when a seed of (task, method) stopped before its schedule's end, else "": the least step
    any stopped seed reached, of the largest schedule among the stopped seeds (seeds of one job share a schedule)."""
    return stopped_range(progress, [task], method)


def stopped_range(progress, tasks, method):
    """stopped_note of a method over several tasks (a shared legend's): "968.5k to 1.0M of 8M steps" from the
    least of the tasks' notes to the largest, one note when they agree, "" when no seed stopped early."""
    least, totals = set(), set()
    for task in tasks:
        stopped = [(last, total) for (t, m, _), (last, total, state) in progress.items()
                   if (t, m) == (task, method) and total and state != "finished"]
        if stopped:
            least.add(min(last for last, _ in stopped))
            totals.add(max(total for _, total in stopped))
    if not least:
        return ""
    steps = " to ".join(dict.fromkeys(short(x) for x in (min(least), max(least))))
    return f"{steps} of {schedule_text(max(totals))} steps"


def schedule_text(total):
    """A schedule's total steps: 8M, 100M, 1k."""
    return f"{total / 1e6 if total >= 1e6 else total / 1e3:.3g}{'M' if total >= 1e6 else 'k'}"


NO_WINDOW = "no seed logged an episode in its last tenth"
STOPPED = ("'X of Y steps': runs stopped at step X of their schedule's Y (--stop-after, or interrupted), not finished "
           "runs of X steps")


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


def window_return(scalars, end=None):
    """(mean, count) of a run's logged episodic returns over the last tenth of its steps, (0.9 X, X], X `end` or the
    step the run reached (its last logged step, `last_step`); (nan, 0) when no episode ended there."""
    end = last_step(scalars) if end is None else end
    window = [v for x, v in scalars.get("charts/episodic_return", []) if 0.9 * end < x <= end]
    return (float(np.mean(window)), len(window)) if window else (np.nan, 0)


def headline_return(scalars):
    """The statistic of the table, comparisons, coefficients and aggregates (see WINDOW)."""
    return window_return(scalars)[0]


def final_return(scalars):
    """The mean of a run's last LAST_EPISODES logged episodic returns (see FINAL)."""
    returns = [v for _, v in scalars.get("charts/episodic_return", [])]
    return float(np.mean(returns[-LAST_EPISODES:])) if returns else np.nan


def final_entropy(scalars):
    """The mean of a run's last LAST_EPISODES logged `losses/entropy` values (one an iteration)."""
    values = [v for _, v in scalars.get("losses/entropy", [])]
    return float(np.mean(values[-LAST_EPISODES:])) if values else np.nan


def mean_std(values):
    """Mean and sample std (ddof 1; 0 for one value) of the finite values, and their count."""
    values = np.array([v for v in values if np.isfinite(v)])
    if not len(values):
        return np.nan, np.nan, 0
    return values.mean(), values.std(ddof=1) if len(values) > 1 else 0.0, len(values)


def smoothed_curve(points, smooth):
    """A run's (step, value) points as a running mean over `smooth` points: (steps, values)."""
    steps, values = np.array([p[0] for p in points], float), np.array([p[1] for p in points], float)
    if smooth > 1 and len(values) >= smooth:
        values = np.convolve(values, np.ones(smooth) / smooth, mode="valid")
        steps = steps[smooth - 1:]
    return steps, values


def steps_label(x, _=None):
    return f"{x / 1e6:g}M" if abs(x) >= 1e6 else f"{x / 1e3:g}k" if x else "0"


# the return range of tasks whose rewards are bounded (an id ending in "/" is a prefix of ids): return bands are
# clipped to it and the aggregates normalize by it
RETURN_RANGES = {"dm_control/": (0.0, 1000.0), "Cartpole": (0.0, 500.0)}  # DeepMind Control; IsaacGym's Cartpole
ENTROPY_LABEL = "entropy (nats, summed over action dimensions)"
# a run resumed where an iteration's wall time is this many times its run's median and at least RESUME_SECONDS:
# a restart (and its torch.compile) takes tens of seconds, a checkpoint write or a busy core does not
RESUME_GAP, RESUME_SECONDS = 10, 30.0
GRID_TASKS = 16  # more tasks than this: a grid of GRID_COLUMNS small panels, one legend below it
GRID_COLUMNS = 8


def range_key(task):
    """The key of RETURN_RANGES that holds the task, or None."""
    return next((key for key in RETURN_RANGES if task == key or key.endswith("/") and task.startswith(key)), None)


def return_range(task):
    """The task's (low, high) return range of RETURN_RANGES, or None."""
    return RETURN_RANGES.get(range_key(task))


def short_task(task):
    """A DeepMind Control id without "dm_control/" and "-v0" (a small panel's title); others as they are."""
    return re.sub(r"-v0$", "", task[len("dm_control/"):]) if task.startswith("dm_control/") else task


def resume_steps(data):
    """{(task, method, seed): [step, ...]}: the first iteration after each resume of a run, where its wall time
    jumps (RESUME_GAP, RESUME_SECONDS); an iteration rerun after a resume keeps its first wall time (read_events)."""
    found = {}
    for run, table in data.iterations.groupby("run", sort=False):
        table = table.sort_values("step")
        gaps = np.diff(table["wall_time"].to_numpy())
        if len(gaps) < 2 or not np.isfinite(gaps).all():
            continue
        jumps = table["step"].to_numpy()[1:][gaps > max(RESUME_GAP * np.median(gaps), RESUME_SECONDS)]
        if len(jumps):
            row = table.iloc[0]
            found[row["task"], row["method"], int(row["seed"])] = [int(x) for x in jumps]
    return found


def seeds_label(method, n, note=""):
    """A legend's "RPO (alpha 0.5), 3 seeds; 1.0M of 8M steps"."""
    return f"{display_name(method)}, {n} seed{'s' * (n != 1)}{'; ' * bool(note)}{note}"


def draw_reference(ax, task, mean, std, color, label):
    """A published final return beyond the x-axis, as a short band (mean ± std) with a marker at the panel's right
    edge, clipped to the task's return range."""
    import matplotlib.patches
    import matplotlib.transforms

    low, high = return_range(task) or (-np.inf, np.inf)
    at_edge = matplotlib.transforms.blended_transform_factory(ax.transAxes, ax.transData)  # x in the panel, y data
    y, bottom, top = (float(np.clip(v, low, high)) for v in (mean, mean - std, mean + std))
    ax.add_patch(matplotlib.patches.Rectangle((0.92, bottom), 0.08, top - bottom, transform=at_edge, color=color,
                                              alpha=0.25, lw=0, clip_on=False))
    return ax.plot([0.92, 1.0], [y, y], transform=at_edge, color=color, lw=2, marker="<", markevery=[1], ms=6,
                   clip_on=False, label=label)[0]


def plot_curves(runs, tag, ylabel, path, smooth, progress=None, references=None, resumes=None):
    """One panel per task (each its own x-range, 0 to the furthest step its runs reached), each method's mean over
    seeds with a band of one sample std (clipped to the task's return range on returns), `references`' published
    finals at the right edge (read_reference's), and a tick at the bottom where a run paused or resumed
    (`resumes`, resume_steps')."""
    import matplotlib.lines
    import matplotlib.ticker
    import matplotlib.transforms

    plt = pyplot()
    tasks = sorted({t for t, _ in runs})
    grid = len(tasks) > GRID_TASKS
    cols = GRID_COLUMNS if grid else min(4, len(tasks))
    rows = -(-len(tasks) // cols)
    width, height = (2.3, 1.8) if grid else (4.2, 3.2)
    fig, axes = plt.subplots(rows, cols, figsize=(width * cols, height * rows + 0.8), squeeze=False,
                             layout="constrained")
    methods = method_order(runs)
    colors, shared, published = colors_of(methods), {}, {}
    ends = {t: max(last_step(s) for (task, _), seeds in runs.items() if task == t for s in seeds.values())
            for t in tasks}
    one_legend = len(tasks) > 1 or len(methods) > 6  # one for the figure, below: a panel's own covers its curves
    resumed = matplotlib.lines.Line2D([], [], color="0.3", ls="none", marker="|", ms=10, mew=1.5,
                                      label="a run paused or resumed here (a gap in its iterations' wall times)")
    any_resumed = False
    for ax, task in zip(axes.flat, tasks):
        panel_resumed = False
        for method in methods:
            seeds = runs.get((task, method), {})
            curves = [s[tag] for s in seeds.values() if s.get(tag)]
            if not curves:
                continue
            smoothed = [smoothed_curve(c, smooth) for c in curves]
            # only the steps every seed has reached: beyond them a "mean over n" would be fewer seeds' (at a
            # sweep's end, the one seed whose last episode ended last)
            start, end = max(steps[0] for steps, _ in smoothed), min(steps[-1] for steps, _ in smoothed)
            if start > end:
                print(f"[plot] {task} {method}: its seeds' {tag} curves share no step (a seed just started?); "
                      "not drawn", file=sys.stderr)
                continue
            grid_steps = np.linspace(start, end, 200)
            values = np.array([np.interp(grid_steps, steps, v) for steps, v in smoothed])
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # one seed: no std
                mean, std = values.mean(0), values.std(0, ddof=1)  # the sample std, as the table's
            low, high = (tag == "charts/episodic_return" and return_range(task)) or (-np.inf, np.inf)
            note = stopped_note(progress or {}, task, method)
            line, = ax.plot(grid_steps, mean, color=colors[method], ls=line_style(method),
                            label=seeds_label(method, len(curves), note), lw=1.5 if not grid else 1.0)
            ax.fill_between(grid_steps, np.clip(mean - std, low, high), np.clip(mean + std, low, high),
                            color=colors[method], alpha=0.2, lw=0)
            _, most, drawn = shared.get(method, (None, 0, []))
            shared[method] = (line, max(len(curves), most), drawn + [task])
            resumed_at = sorted(x for seed in seeds for x in (resumes or {}).get((task, method, seed), []))
            if resumed_at:  # x in data, y at the panel's bottom edge
                at_bottom = matplotlib.transforms.blended_transform_factory(ax.transData, ax.transAxes)
                ax.plot(resumed_at, [0.0] * len(resumed_at), transform=at_bottom, color=colors[method], ls="none",
                        marker="|", ms=10, mew=1.5, clip_on=False)
                panel_resumed = any_resumed = True
        for method, source, steps, cells in references or []:
            if (task, method) in runs:
                for mean, std, _ in cells.get(task, []):
                    label = f"{display_name(method)}: {source}, {short(steps)} final"
                    published[label] = draw_reference(ax, task, mean, std, colors[method], label)
        ax.set_xlim(0, ends[task])
        ax.xaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(steps_label))
        differ = len(set(ends.values())) > 1  # panels of different budgets side by side: each says its own
        title = short_task(task) if grid else task
        ax.set_title(title + (f" ({short(ends[task])} steps)" if differ else ""), fontsize=7 if grid else 10)
        ax.grid(alpha=0.3)
        if grid:
            ax.tick_params(labelsize=6)
        if ax in axes.flat[len(tasks) - cols:]:  # the bottom of its column: a figure's x-label would sit under
            ax.set_xlabel("timesteps", fontsize=7 if grid else 10)  # the legend
        if not one_legend:
            ax.legend(handles=ax.get_legend_handles_labels()[0] + [resumed] * panel_resumed, fontsize=7)
    for ax in axes.flat[len(tasks):]:
        ax.axis("off")
    fig.supylabel(ylabel, fontsize=9 if grid else 10)  # one for the figure: a panel's own would crowd its neighbour
    if one_legend:
        handles = [line for line, _, _ in shared.values()] + list(published.values()) + [resumed] * any_resumed
        # the range of the tasks' notes: never a shorter finished run
        labels = [seeds_label(m, n, stopped_range(progress or {}, drawn, m)) for m, (_, n, drawn) in shared.items()]
        labels += list(published) + [resumed.get_label()] * any_resumed
        fit_legend(fig, handles, labels)
    title = "mean over seeds ± one sample std (ddof 1)" + (f", running mean of {smooth}" if smooth > 1 else "")
    if any(stopped_note(progress or {}, t, m) for t, m in runs):
        title += f"; {STOPPED}"
    # wrapped to the figure's width: a long title would widen the canvas of one small panel
    fig.suptitle(textwrap.fill(f"{ylabel}: {title}", int(width * cols * 11)), fontsize=9)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def fit_legend(fig, handles, labels, most=4):
    """A legend below the figure's panels in as many columns (up to `most`) as fit its width, its labels wrapped
    to the width when one column is too wide; measured with the renderer (a legend's width does not depend on the
    layout: no draw), placed once."""
    renderer = fig.canvas.get_renderer()

    def width(ncol, texts):
        legend = fig.legend(handles, texts, loc="outside lower center", ncol=ncol, fontsize=8)
        measured = legend.get_window_extent(renderer).width
        legend.remove()
        return measured

    ncol = next((n for n in range(min(most, len(handles)), 1, -1) if width(n, labels) <= fig.bbox.width), 1)
    for chars in (None, *range(160, 19, -20)):  # one column still too wide: wrap its labels shorter
        texts = labels if chars is None else [textwrap.fill(label, chars) for label in labels]
        if ncol > 1 or width(1, texts) <= fig.bbox.width:
            break
    return fig.legend(handles, texts, loc="outside lower center", ncol=ncol, fontsize=8)


def table_rows(runs):
    """[(task, method, n, mean, std, final n, final mean, final std)] of each (task, method) that logged an episode:
    the headline return (n: the seeds with an episode in their last tenth; 0, mean and std nan, if none had) and the
    final return; std over seeds with ddof=1 (0 for one seed)."""
    rows = []
    for (task, method), seeds in sorted(runs.items()):
        final_mean, final_std, final_n = mean_std([final_return(s) for s in seeds.values()])
        if final_n:
            mean, std, n = mean_std([headline_return(s) for s in seeds.values()])
            rows.append((task, method, n, mean, std, final_n, final_mean, final_std))
    return rows


def write_runs(runs, data, out):
    """runs.csv: one line per run, what the table is made of, and the runs' part of the data (RUN_COLUMNS);
    last_step is X, the step the run reached; window_episodes the episodes in its last tenth."""
    def cell(v):
        return "" if v is None else v

    with open(out / "runs.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(RUN_COLUMNS + ["window_return", "window_episodes", "final_return", "final_entropy",
                                       "episodes", "last_step"])
        for r in data.runs:
            scalars = runs[r["task"], r["method"]][r["seed"]]
            window, count = window_return(scalars)
            writer.writerow([cell(r[k]) for k in RUN_COLUMNS] + [
                f"{window:.4f}", count, f"{final_return(scalars):.4f}", f"{final_entropy(scalars):.4f}",
                len(scalars.get("charts/episodic_return", [])), last_step(scalars)])


def mean_cell(mean, std, n, digits=2, note=""):
    """`mean ± std (n)`; one seed has no interval, and says so."""
    spread = f" ± {std:.{digits}f} ({n}" if n > 1 else " (1 seed, no interval"
    return f"{mean:.{digits}f}{spread}{'; ' * bool(note)}{note})"


def read_reference(path):
    """[(method, source, steps, {task: [(mean, std, seeds), ...]})], one for each (method, source, steps) of a CSV of
    published final returns (task, method, mean, std, seeds, steps, source) in the file's order, or a one-line exit
    naming what is wrong."""
    columns = ["task", "method", "mean", "std", "seeds", "steps", "source"]
    try:
        with open(path, newline="") as f:
            rows = list(csv.DictReader(f))
        if not rows or set(columns) - set(rows[0]):
            raise ValueError(f"it needs the columns {', '.join(columns)}")
        reference = {}
        for r in rows:
            cells = reference.setdefault((r["method"], r["source"], float(r["steps"])), {})
            cells.setdefault(r["task"], []).append((float(r["mean"]), float(r["std"]), int(r["seeds"])))
    except (OSError, ValueError, KeyError, TypeError) as e:
        sys.exit(f"error: cannot read the reference {path} ({e}); give a CSV with the columns {', '.join(columns)}")
    return [(*key, cells) for key, cells in reference.items()]


def write_table(rows, methods, out, progress=None, reference=None):
    tasks = sorted({r[0] for r in rows})
    notes = {(r[0], r[1]): stopped_note(progress or {}, r[0], r[1]) for r in rows}
    cell = {(r[0], r[1]): mean_cell(r[3], r[4], r[2], note=notes[r[0], r[1]]) if r[2] else
            f"– ({NO_WINDOW}{'; ' * bool(notes[r[0], r[1]])}{notes[r[0], r[1]]})" for r in rows}
    caption = (f"{WINDOW}; table.csv and runs.csv also give the {FINAL}"
               + (f"; {STOPPED}" if any(notes.values()) else ""))
    columns = [(m, m, lambda t, m=m: cell.get((t, m), "–")) for m in methods]
    for m, source, steps, published in reference or []:  # after the method's own column and earlier references
        at = max((i + 1 for i, (method, _, _) in enumerate(columns) if method == m), default=len(columns))
        cells = {t: " / ".join(f"{mean:.2f} ± {std:.2f} ({n})" for mean, std, n in values)  # several rows: one cell
                 for t, values in published.items()}
        columns.insert(at, (m, f"{m}: {source}, {short(steps)}", lambda t, cells=cells: cells.get(t, "–")))
    if reference:
        caption += ("; a column `method: source, steps` holds published final returns, mean ± std (seeds), at "
                    "their own step counts")
    lines = [f"_{caption}_", "", "| task | " + " | ".join(label for _, label, _ in columns) + " |",
             "|" + "---|" * (len(columns) + 1)]
    lines += [f"| {t} | " + " | ".join(value(t) for _, _, value in columns) + " |" for t in tasks]
    (out / "table.md").write_text("\n".join(lines) + "\n")
    with open(out / "table.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["task", "method", "seeds", "window_return_mean", "window_return_std", "final_seeds",
                         "final_return_mean", "final_return_std", "stopped_early"])
        writer.writerows([(t, m, n, f"{mean:.4f}" if n else "", f"{std:.4f}" if n > 1 else "", final_n,
                           f"{final_mean:.4f}", f"{final_std:.4f}" if final_n > 1 else "", notes[t, m])
                          for t, m, n, mean, std, final_n, final_mean, final_std in rows])
    return "\n".join(lines)


def permutation_p(a, b, most=20000, seed=0):
    """Two-sided p-value of the difference of means of a and b under exchangeable labels: exact over every split of
    the pooled values when there are at most `most` of them (3 seeds against 3: 20 splits, so never below 0.1),
    else from `most` random splits and the observed one ((k + 1) / (most + 1): never 0)."""
    from itertools import combinations
    from math import comb

    pooled, n, observed = np.concatenate([a, b]), len(a), abs(np.mean(a) - np.mean(b))
    exact = comb(len(pooled), n) <= most
    if exact:
        splits = [np.isin(np.arange(len(pooled)), chosen) for chosen in combinations(range(len(pooled)), n)]
    else:
        rng = np.random.default_rng(seed)
        splits = [np.isin(np.arange(len(pooled)), rng.choice(len(pooled), n, replace=False)) for _ in range(most)]
    diffs = np.array([abs(pooled[s].mean() - pooled[~s].mean()) for s in splits])
    as_large = int(np.sum(diffs >= observed - 1e-9 * max(1.0, observed)))
    return as_large / len(splits) if exact else (as_large + 1) / (len(splits) + 1)


def comparison_rows(runs, baseline="ppo"):
    """[(task, method, n, baseline's n, difference of mean returns, pairs above, pairs, p)] of every other method
    against `baseline` on each task both ran, by the headline return (the table's): `pairs above` counts the (seed,
    baseline seed) pairs in which the method's return is the higher (ties count a half), and p is `permutation_p`'s."""
    rows = []
    for (task, method), seeds in sorted(runs.items()):
        if method == baseline or (task, baseline) not in runs:
            continue
        a = np.array([v for v in map(headline_return, seeds.values()) if np.isfinite(v)])
        b = np.array([v for v in map(headline_return, runs[task, baseline].values()) if np.isfinite(v)])
        if len(a) and len(b):
            above = float(sum((x > y) + 0.5 * (x == y) for x in a for y in b))
            rows.append((task, method, len(a), len(b), a.mean() - b.mean(), above, len(a) * len(b),
                         permutation_p(a, b)))
    return rows


def write_comparisons(rows, out, progress=None, baseline="ppo", name="comparisons"):
    notes = {(r[0], r[1]): stopped_note(progress or {}, r[0], r[1]) for r in rows}
    lines = [f"_each method against {baseline} on each task, by the table's {RUN_WINDOW}: the difference "
             "of the means, "
             f"the share of (seed, {baseline} seed) pairs in which the method is the higher (ties a half), and the "
             "two-sided permutation p-value of the difference (exact over every split of the pooled seeds: with 3 "
             "seeds against 3 no split of 20 can give less than 0.1, so no difference can reach 0.05)"
             + (f"; {STOPPED}" if any(notes.values()) else "") + "_", "",
             f"| task | method | seeds (vs {baseline}) | difference | pairs above | p |", "|---|---|---|---|---|---|"]
    lines += [f"| {t} | {m} | {n} ({nb}{'; ' * bool(notes[t, m])}{notes[t, m]}) | {d:+.2f} | {above:g}/{pairs} | "
              f"{p:.3f} |" for t, m, n, nb, d, above, pairs, p in rows]
    (out / f"{name}.md").write_text("\n".join(lines) + "\n")
    with open(out / f"{name}.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["task", "method", "seeds", f"{baseline}_seeds", "difference", "pairs_above", "pairs", "p",
                         "stopped_early"])
        writer.writerows([(t, m, n, nb, f"{d:.4f}", f"{above:g}", pairs, f"{p:.4f}", notes[t, m])
                          for t, m, n, nb, d, above, pairs, p in rows])
    return "\n".join(lines)


def at_steps_rows(runs, steps):
    """[(task, method, step, n, mean, std, least episodes)] at each of `steps`: mean and sample std over the seeds that
    reached the step of each run's mean logged return over its last tenth, (0.9 step, step], the value a published
    curve's reader takes at that step; `least episodes`: the fewest episodes any of those seeds logged there."""
    rows = []
    for (task, method), seeds in sorted(runs.items()):
        for step in steps:
            means, counts = [], []
            for scalars in seeds.values():
                mean, count = window_return(scalars, step)
                if last_step(scalars) >= step and count:
                    means.append(mean)
                    counts.append(count)
            if means:
                mean, std, n = mean_std(means)
                rows.append((task, method, step, n, mean, std, min(counts)))
    return rows


def write_at_steps(rows, out):
    lines = ["_the return at a step X: each run's mean logged episodic return over (0.9 X, X], then the mean ± std "
             "over the seeds (n) that reached X; episodes: the fewest a seed logged in that window_", "",
             "| task | method | step | return | episodes |", "|---|---|---|---|---|"]
    lines += [f"| {t} | {m} | {short(x)} | {mean_cell(mean, std, n)} | {e} |" for t, m, x, n, mean, std, e in rows]
    (out / "at_steps.md").write_text("\n".join(lines) + "\n")
    with open(out / "at_steps.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["task", "method", "step", "seeds", "mean", "std", "least_episodes"])
        writer.writerows([(t, m, x, n, f"{mean:.4f}", f"{std:.4f}", e) for t, m, x, n, mean, std, e in rows])
    return "\n".join(lines)


def coefficient_rows(runs):
    """[(family, task, method, value, n, return mean, return std, entropy mean, entropy std)] of each sweep of two
    or more coefficients on a task, by value; mean and sample std over seeds."""
    rows = []
    members = {}
    for task, method in runs:
        if coefficient(method) is not None:
            members.setdefault((coefficient(method)[0], task), []).append(method)
    for (family, task), methods in sorted(members.items()):
        if len(methods) < 2:
            continue
        for method in sorted(methods, key=lambda m: coefficient(m)[1]):
            seeds = runs[task, method].values()
            ret_mean, ret_std, n = mean_std([headline_return(s) for s in seeds])
            ent_mean, ent_std, _ = mean_std([final_entropy(s) for s in seeds])
            rows.append((family, task, method, coefficient(method)[1], n, ret_mean, ret_std, ent_mean, ent_std))
    return rows


def write_coefficients(rows, out, progress=None):
    notes = {(r[1], r[2]): stopped_note(progress or {}, r[1], r[2]) for r in rows}
    with open(out / "coefficients.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["family", "task", "method", "coefficient", "seeds", "window_return_mean", "window_return_std",
                         "final_entropy_mean", "final_entropy_std", "stopped_early"])
        writer.writerows([(*r[:5], *(f"{v:.4f}" for v in r[5:]), notes[r[1], r[2]]) for r in rows])
    lines = [f"_{WINDOW}; final entropy: the mean of the last {LAST_EPISODES} logged `losses/entropy` values of "
             f"each run, mean ± std over seeds{f'; {STOPPED}' if any(notes.values()) else ''}_", "",
             "| task | method | coefficient | return | final entropy |", "|---|---|---|---|---|"]
    lines += [f"| {task} | {method} | {value:g} | {mean_cell(rm, rs, n, note=notes[task, method])} | "
              f"{mean_cell(em, es, n, 3, notes[task, method])} |" for _, task, method, value, n, rm, rs, em, es in rows]
    (out / "coefficients.md").write_text("\n".join(lines) + "\n")
    return "\n".join(lines)


def plot_coefficients(runs, rows, path, progress=None):
    """Final return and final entropy against the coefficient, one row of two panels per sweep and task, on a log
    axis (symlog, linear below the smallest nonzero coefficient, when 0 is one); PPO and RPO as dashed lines. A point
    or line of runs stopped early carries its "X of Y steps"."""
    plt = pyplot()
    panels = sorted({(r[0], r[1]) for r in rows})
    fig, axes = plt.subplots(len(panels), 2, figsize=(9, 3.3 * len(panels)), squeeze=False)
    colors = colors_of(method_order(runs))
    for (family, task), (ret_ax, ent_ax) in zip(panels, axes):
        mine = [r for r in rows if (r[0], r[1]) == (family, task)]
        values = np.array([r[3] for r in mine])
        entropy_label = "final " + ENTROPY_LABEL.replace(" (", "\n(")  # on two lines: it is longer than a panel
        for ax, mean_at, std_at, ylabel, final in ((ret_ax, 5, 6, "return over the last tenth", headline_return),
                                                   (ent_ax, 7, 8, entropy_label, final_entropy)):
            ax.plot(values, [r[mean_at] for r in mine], color="0.5", lw=1, zorder=1)
            for r in mine:
                ax.errorbar(r[3], r[mean_at], yerr=r[std_at], fmt="o", color=colors[r[2]], capsize=3, zorder=2)
                if note := stopped_note(progress or {}, task, r[2]):
                    ax.annotate(note, (r[3], r[mean_at]), xytext=(4, 4), textcoords="offset points", fontsize=6)
            for baseline in (m for m in ("ppo", RPO) if (task, m) in runs):
                mean, _, n = mean_std([final(s) for s in runs[task, baseline].values()])
                note = stopped_note(progress or {}, task, baseline)
                ax.axhline(mean, color=colors[baseline], ls="--", lw=1.2, label=seeds_label(baseline, n, note))
            if (values > 0).all():
                ax.set_xscale("log")
            else:
                ax.set_xscale("symlog", linthresh=values[values > 0].min() if (values > 0).any() else 1.0)
            ax.set_xlabel(f"{family.rsplit('_', 1)[1]} ({family})")
            ax.set_ylabel(ylabel)
            ax.set_title(task, fontsize=10)
            ax.grid(alpha=0.3)
            if ax.get_legend_handles_labels()[0]:
                ax.legend(fontsize=7)
    stopped = any(stopped_note(progress or {}, r[1], r[2]) for r in rows) or any(
        stopped_note(progress or {}, task, m) for _, task in panels for m in ("ppo", RPO))
    fig.suptitle("final values against the coefficient: mean over seeds ± one sample std (ddof 1)"
                 + (f";\n{STOPPED}" if stopped else ""), fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def normalized_scores(runs, methods, at=None):
    """{method: (runs x tasks) array} of normalized returns, the tasks every method ran, each method's run count cut
    to its smallest over those tasks; and a sentence saying how they were normalized. The return is the headline
    one (a task where a run has none is left out) or, `at` a step, each run's over (0.9 at, at] of the runs that
    reached it (a task where a method has none is left out). A task of RETURN_RANGES is normalized by its range;
    others min-max over every run of every method. And the normalization alone, in words (a figure's caption)."""
    ran = sorted(t for t in {t for t, _ in runs} if all((t, m) in runs for m in methods))
    if at is None:
        returns = {(t, m): np.array([headline_return(s) for _, s in sorted(runs[t, m].items())])
                   for t in ran for m in methods}
        tasks = [t for t in ran if all(np.isfinite(returns[t, m]).all() for m in methods)]
        why = "a run there logged no episode in its last tenth"
    else:
        returns = {(t, m): np.array([v for _, s in sorted(runs[t, m].items()) if last_step(s) >= at
                                     and np.isfinite(v := window_return(s, at)[0])]) for t in ran for m in methods}
        tasks = [t for t in ran if all(len(returns[t, m]) for m in methods)]
        why = f"a method has no run that reached {short(at)} with an episode in (0.9 X, X]"
    if left := sorted(set(ran) - set(tasks)):
        print(f"[plot] aggregates{f' at {short(at)}' if at else ''} leave out {', '.join(left)}: {why}",
              file=sys.stderr)
    if not tasks:
        return {}, tasks, "", ""
    scores = {}
    for t in tasks:
        if return_range(t):
            low, high = return_range(t)
        else:  # min-max over every run of every method in the table
            pooled = np.concatenate([returns[t, m] for m in methods])
            low, high = pooled.min(), pooled.max()
        for m in methods:
            scores[t, m] = (returns[t, m] - low) / (high - low if high > low else 1.0)
    matrices = {}
    for m in methods:
        n = min(len(scores[t, m]) for t in tasks)
        matrices[m] = np.stack([scores[t, m][:n] for t in tasks], axis=1)
    statistic = RUN_WINDOW if at is None else (f"return at {short(at)}: each run's mean logged episodic return "
                                               f"over ({0.9 * at:g}, {at:g}], of the runs that reached {at:g}")
    normalized = normalization({range_key(t) for t in tasks})
    return matrices, tasks, f"normalized scores of the {statistic}: {normalized}; tasks: {', '.join(tasks)}", \
        normalized


def normalization(keys):
    """How scores were normalized, in words, of the RETURN_RANGES keys of the tasks (None: a task of none)."""
    words = [f"{'DeepMind Control' if key == 'dm_control/' else key} return / {RETURN_RANGES[key][1]:g}"
             if RETURN_RANGES[key][0] == 0 else f"{key} (return - {RETURN_RANGES[key][0]:g}) / "
             f"{RETURN_RANGES[key][1] - RETURN_RANGES[key][0]:g}" for key in sorted(keys - {None})]
    return "; ".join(words + ["other tasks min-max over every run of the methods"] * (None in keys))


def improvement_pairs(methods):
    """The probability-of-improvement pairs (better, worse): RPO over each other method, each other RPO variant
    over PPO (figure 11's alpha 0.01, figure 4's annealing), each `rpo_<dist>` over its `ppo_<dist>`."""
    ppo, rpo = ppo_and_rpo(methods)
    pairs = [(rpo, m) for m in methods if m != rpo] if rpo in methods else []
    pairs += [(m, ppo) for m in methods if ppo in methods and m.startswith("rpo") and m != rpo]
    pairs += [(p, b) for b, p in perturbed_pairs(methods)]
    return list(dict.fromkeys(pairs))


SCORE_METRICS = ["IQM", "mean", "optimality gap"]  # of each method's scores, in aggregate_rows' order


def aggregate_rows(rly, metrics, matrices, methods, reps):
    """[(method or "better > worse", metric, estimate, ci low, ci high)]: rliable's IQM, mean and optimality gap
    of each method's scores and P(improvement) of each improvement_pairs pair, with 95% stratified-bootstrap
    intervals of `reps` resamples; the same numbers on every call."""
    # the same intervals on every run of plot.py: rliable 1.2's bootstraps draw their resamples from numpy's global
    # generator (np.random.choice), whatever random_state they are given
    rng = np.random.RandomState(0)
    np.random.seed(0)
    warnings.filterwarnings("ignore", "random_state is deprecated", FutureWarning)  # arch's, inside rliable

    def scores(matrix):
        return np.array([metrics.aggregate_iqm(matrix), metrics.aggregate_mean(matrix),
                         metrics.aggregate_optimality_gap(matrix)])

    point, interval = bootstrap(rly, matrices, scores, reps, rng, "IQM, mean and optimality gap", "method")
    rows = [(m, name, point[m][i], interval[m][0][i], interval[m][1][i])
            for m in methods for i, name in enumerate(SCORE_METRICS)]
    pairs = {f"{a},{b}": (matrices[a], matrices[b]) for a, b in improvement_pairs(methods)}
    if pairs:
        p_point, p_interval = bootstrap(rly, pairs, probability_of_improvement, reps, rng, "P(improvement)",
                                         "pair")
        rows += [(pair.replace(",", " > "), "P(improvement)", float(p_point[pair]), *p_interval[pair].reshape(2))
                 for pair in pairs]
    return rows


def probability_of_improvement(scores_x, scores_y):
    """rliable's metrics.probability_of_improvement, the same floats of float64 scores (plot.py's): each task's
    Mann-Whitney U of X over Y (pairs X wins, ties counting half) over the pairs' count, averaged over tasks (NaN
    where a task has a NaN score). rliable calls scipy's mannwhitneyu for every task of every resample, p-value
    included: 48 tasks took 560 s at 10,000 resamples; this counts the same U for all tasks at once."""
    x, y = scores_x[:, None, :], scores_y[None, :, :]
    wins = (x > y).sum(axis=(0, 1)) + 0.5 * (x == y).sum(axis=(0, 1))
    task_probabilities = wins / (scores_x.shape[0] * scores_y.shape[0])
    task_probabilities[np.isnan(scores_x).any(axis=0) | np.isnan(scores_y).any(axis=0)] = np.nan
    return np.mean(task_probabilities)


def aggregate_caption(matrices, tasks, progress, normalized, at=None):
    """The line a figure of aggregates states: its tasks, budget (the steps its runs reached or `at`, of their
    schedule), the return's window, seeds and normalization (normalized_scores' words)."""
    keys = [k for k in progress if k[0] in tasks and k[1] in matrices]
    lasts = [progress[k][0] for k in keys]
    totals = sorted({progress[k][1] for k in keys if progress[k][1]})
    of = f" of {' / '.join(schedule_text(t) for t in totals)} steps" if totals else " steps"
    parts = [f"{len(tasks)} task{'s' * (len(tasks) != 1)}"]
    if at:
        parts.append(f"at {short(at)}{of}")
    elif lasts:  # plot.py's progress of the runs: without it (a caller's own runs) no budget to state
        parts.append(f"runs reached {' to '.join(dict.fromkeys([short(min(lasts)), short(max(lasts))]))}{of}")
    parts.append(f"each run's mean return over ({short(0.9 * at)}, {short(at)}]" if at else
                 "each run's mean return over the last tenth of its steps")
    seeds = sorted({m.shape[0] for m in matrices.values()})
    parts.append(f"{seeds[0]} seed{'s' * (seeds[0] != 1)} a task" if len(seeds) == 1 else
                 "seeds a task: " + ", ".join(f"{display_name(m)} {v.shape[0]}" for m, v in matrices.items()))
    return "; ".join(parts + [normalized])


def aggregates(runs, methods, out, reps, progress=None, at=None):
    """aggregates.md/.csv/.png and improvement.png of the headline return; `at` a list of steps: aggregates_at.md,
    .csv and .png of each run's return at each step instead (issue 46's 0.5M and 1M), each step's bootstrap
    seeded alike."""
    try:
        from rliable import library as rly
        from rliable import metrics
    except ImportError as e:
        print(f"[plot] no aggregates: rliable is missing ({e}); fix: pip install -e '.[benchmarks]'", file=sys.stderr)
        return None
    groups = []  # (step or None, rows, caption, how, matrices)
    for step in at or [None]:
        matrices, tasks, how, normalized = normalized_scores(runs, methods, step)
        if not tasks:
            print(f"[plot] no aggregates{f' at {short(step)}' if step else ''}: no task was run by every method, "
                  "with a return in every run", file=sys.stderr)
            continue
        if step:
            print(f"[plot] aggregates at {short(step)}", file=sys.stderr, flush=True)
        rows = aggregate_rows(rly, metrics, matrices, methods, reps)
        caption = aggregate_caption(matrices, tasks, progress or {}, normalized, step)
        groups.append((step, rows, caption, how, matrices, tasks))
    if not groups:
        return None
    name = "aggregates_at" if at else "aggregates"
    with open(out / f"{name}.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["step"] * bool(at) + ["method", "metric", "estimate", "ci95_low", "ci95_high"])
        writer.writerows([[step] * bool(at) + [m, k, f"{v:.4f}", f"{lo:.4f}", f"{hi:.4f}"]  # see .md
                          for step, rows, *_ in groups for m, k, v, lo, hi in rows])
    lines = []
    for step, rows, caption, how, matrices, tasks in groups:
        runs_per = ", ".join(f"{m} {matrices[m].shape[0]}" for m in methods)
        notes = sorted({n for t in tasks for m in methods if (n := stopped_note(progress or {}, t, m))})
        stopped = f"; runs stopped early ({', '.join(notes)}): {STOPPED}" if notes and not step else ""
        if step:
            lines += [f"## at {short(step)} steps", ""]
        lines += [f"_{how}; runs per method: {runs_per}; 95% stratified-bootstrap intervals ({reps} resamples)"
                  f"{stopped}_", "", "| method | metric | estimate | 95% interval |", "|---|---|---|---|"]
        one = {m for m in methods if matrices[m].shape[0] == 1}  # one run a task: every resample is the same
        alone = [m in one or k == "P(improvement)" and set(m.split(" > ")) & one for m, k, *_ in rows]
        lines += [f"| {m} | {k} | {v:.3f} | {'1 seed, no interval' if a else f'[{lo:.3f}, {hi:.3f}]'} |"
                  for (m, k, v, lo, hi), a in zip(rows, alone)]
        lines.append("")
    (out / f"{name}.md").write_text("\n".join(lines).rstrip() + "\n")
    plot_aggregates(groups, methods, out / f"{name}.png", reps)
    if not at and improvement_pairs(methods):
        plot_improvement(groups[0], out / "improvement.png", reps)
    return "\n".join(lines).rstrip()


def plot_aggregates(groups, methods, path, reps):
    """IQM, mean and optimality gap with their intervals, a row of three panels for each group (a step of
    --aggregate-at, or the headline), each titled with its caption."""
    plt = pyplot()
    colors = colors_of(methods)
    fig = plt.figure(figsize=(10, (0.9 + 0.32 * len(methods)) * len(groups) + 0.5), layout="constrained")
    for row, (step, rows, caption, _, matrices, _) in zip(fig.subfigures(len(groups), 1, squeeze=False)[:, 0],
                                                         groups):
        axes = row.subplots(1, len(SCORE_METRICS), sharey=True)
        # the whole of the normalized scale (wider only where a score or interval leaves it): a difference reads at
        # its size, not at the width of a panel fitted to it
        values = [x for r in rows if r[0] in methods for x in r[2:]]
        for ax, metric in zip(axes, SCORE_METRICS):
            for y, method in enumerate(methods[::-1]):  # the first method on top
                _, _, v, lo, hi = next(r for r in rows if r[:2] == (method, metric))
                ax.plot([lo, hi], [y, y], color=colors[method], lw=6, alpha=0.5, solid_capstyle="butt")
                ax.plot([v], [y], color="k", marker="|", ms=12, mew=2)
            ax.set_xlim(min(0.0, *values) - 0.02, max(1.0, *values) + 0.02)
            for y, method in enumerate(methods[::-1]):
                if matrices[method].shape[0] == 1:  # every resample the same
                    note_no_interval(ax, next(r for r in rows if r[:2] == (method, metric))[2], y)
            ax.set_title(metric + " (lower is better)" * (metric == "optimality gap"), fontsize=9)
            ax.set_yticks(range(len(methods)), [display_name(m) for m in methods[::-1]], fontsize=8)
            ax.set_ylim(-0.6, len(methods) - 0.4)
            ax.grid(axis="x", alpha=0.3)
            ax.tick_params(axis="x", labelsize=8)
        row.supxlabel("normalized score", fontsize=9)
        row.suptitle(textwrap.fill(caption, 130), fontsize=8)
    any_interval = any(m.shape[0] > 1 for *_, matrices, _ in groups for m in matrices.values())
    fig.suptitle("rliable's aggregates: point estimate (black)" + (
        f" and 95% stratified-bootstrap interval ({reps} resamples)" if any_interval else
        "; one seed a task: no interval"), fontsize=10)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def note_no_interval(ax, x, y):
    """"1 seed, no interval" beside a point, on the side of the panel with room for it."""
    low, high = ax.get_xlim()
    right = x > (low + high) / 2
    ax.annotate("1 seed, no interval", (x, y), xytext=(-6 if right else 6, 5), textcoords="offset points",
                fontsize=7, ha="right" if right else "left")


def plot_improvement(group, path, reps):
    """P(better > worse) of each pair on a fixed [0, 1] axis (0.5: neither), its interval as a bar; a pair of one
    seed a task is a point that says it has no interval."""
    plt = pyplot()
    _, rows, caption, _, matrices, _ = group
    pairs = [r for r in rows if r[1] == "P(improvement)"][::-1]  # the first pair on top
    fig, ax = plt.subplots(figsize=(6.5, 1.3 + 0.4 * len(pairs)), layout="constrained")
    colors = colors_of(list(matrices))
    for y, (pair, _, v, lo, hi) in enumerate(pairs):
        better, worse = pair.split(" > ")
        if min(matrices[better].shape[0], matrices[worse].shape[0]) > 1:  # else no interval, said below
            ax.plot([lo, hi], [y, y], color=colors[better], lw=6, alpha=0.5, solid_capstyle="butt")
        ax.plot([v], [y], color=colors[better], marker="o", ms=7, mec="k")
    ax.axvline(0.5, color="0.5", ls="--", lw=1)
    ax.set_xlim(-0.03, 1.03)  # the probabilities' whole range, always: a point at 0 or 1 off the spines
    for y, (pair, _, v, *_) in enumerate(pairs):
        if min(matrices[m].shape[0] for m in pair.split(" > ")) == 1:
            note_no_interval(ax, v, y)
    ax.set_xticks(np.linspace(0, 1, 6))
    ax.set_ylim(-0.6, len(pairs) - 0.4)
    ax.set_yticks(range(len(pairs)), [f"P({display_name(p.split(' > ')[0])} > {display_name(p.split(' > ')[1])})"
                                      for p, *_ in pairs], fontsize=8)
    ax.set_xlabel("probability of improvement (0.5: neither)")
    ax.grid(axis="x", alpha=0.3)
    fig.suptitle(textwrap.fill(f"{caption}; 95% stratified-bootstrap intervals ({reps} resamples)", 95), fontsize=8)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def bootstrap(rly, scores, func, reps, rng, what, unit):
    """rliable's interval estimates of each key of `scores`, one key at a time to show progress (a minute or more at
    10,000 resamples): the same numbers as one call, which draws the keys' resamples in the same order."""
    from tqdm import tqdm

    point, interval = {}, {}
    print(f"[plot] aggregates: {what}, {len(scores)} {unit}{'s' * (len(scores) != 1)} x {reps} bootstrap resamples",
          file=sys.stderr, flush=True)
    for key in tqdm(scores, desc=what, unit=unit, disable=None, leave=False):  # a bar on a terminal only
        one_point, one_interval = rly.get_interval_estimates({key: scores[key]}, func, reps=reps, random_state=rng)
        point.update(one_point)
        interval.update(one_interval)
    return point, interval


def is_plot_output(name):
    """Whether a file name is one plot.py writes (with some options), so one it did not write is an earlier run's."""
    if name.startswith("comparisons") and name.endswith((".md", ".csv")):
        return True
    return name in {*DATA_FILES, "returns.png", "entropy.png", "improvement.png", "runs.csv", "table.md", "table.csv",
                    "at_steps.md", "at_steps.csv", "aggregates_at.md", "aggregates_at.csv", "aggregates_at.png",
                    "aggregates.md", "aggregates.csv", "aggregates.png",
                    "coefficients.md", "coefficients.csv", "coefficients.png"}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("runs", nargs="?", help="the folder of runs (a sweep's --out)")
    parser.add_argument("--data", metavar="FOLDER", help="instead of RUNS: the data an earlier plot.py wrote into "
                        "FOLDER (episodes.csv.gz, iterations.csv.gz, runs.csv), no event files needed")
    parser.add_argument("--out", default="figures", help="the folder for the figures, tables and data")
    parser.add_argument("--smooth", type=int, default=1, help="running mean over this many points of each run")
    parser.add_argument("--reps", type=int, default=10000, help="bootstrap resamples of the aggregates")
    parser.add_argument("--env-ids", nargs="+", help="only these tasks (one figure of a folder shared by several)")
    parser.add_argument("--methods", nargs="+", help="only these methods (the run folders' method names)")
    parser.add_argument("--reference", help="a CSV of published final returns to put beside the table's "
                        "(task, method, mean, std, seeds, steps, source)")
    parser.add_argument("--at", nargs="+", type=float, default=[], metavar="STEP",
                        help="also tabulate the return at these steps (at_steps.md: each run's mean over the last "
                        "tenth of the steps up to each), to read against a published curve")
    parser.add_argument("--aggregate-at", nargs="+", type=float, default=[], metavar="STEP",
                        help="also the aggregates (IQM, mean, optimality gap, P(improvement)) of each run's return at "
                        "these steps (its mean over (0.9 X, X]): aggregates_at.md, .csv and .png")
    args = parser.parse_args(argv)
    if (args.runs is None) == (args.data is None):
        parser.error("give either RUNS (a folder of runs) or --data FOLDER (a plot.py output's data), not both")
    for flag, steps in (("--at", args.at), ("--aggregate-at", args.aggregate_at)):
        if any(x <= 0 for x in steps):
            parser.error(f"{flag} takes steps above 0 (got {' '.join(f'{x:g}' for x in steps)})")
    reference = read_reference(args.reference) if args.reference else None
    data, files = load(args.data or args.runs, args.data is not None, args.env_ids, args.methods)
    runs, progress = runs_of(data)
    if not runs:
        sys.exit(f"error: no runs ({'in the data of' if args.data else 'TensorBoard event files under'} "
                 f"{args.data or args.runs})" + (" of the --env-ids and --methods given" if args.env_ids or args.methods
                                                 else ""))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    before = {p.name: p.stat().st_mtime_ns for p in out.iterdir()}  # to say what this run wrote, not what was there
    methods = method_order(runs)
    plot_curves(runs, "charts/episodic_return", "episodic return", out / "returns.png", args.smooth, progress,
                reference or [], resume_steps(data))
    plot_curves(runs, "losses/entropy", ENTROPY_LABEL, out / "entropy.png", args.smooth, progress,
                resumes=resume_steps(data))
    for name, blob in files.items():
        (out / name).write_bytes(blob)
    print(write_table(table_rows(runs), methods, out, progress, reference))
    write_runs(runs, data, out)
    rows = coefficient_rows(runs)
    if rows:
        print()
        print(write_coefficients(rows, out, progress))
        plot_coefficients(runs, rows, out / "coefficients.png", progress)
    baseline = ppo_and_rpo(methods)[0]
    if comparisons := comparison_rows(runs, baseline):
        print()
        print(write_comparisons(comparisons, out, progress, baseline))
    # figure 5: each perturbed distribution against its own base too (rpo_laplace against ppo_laplace)
    for base, perturbed in perturbed_pairs(methods):
        pair = {k: v for k, v in runs.items() if k[1] in (base, perturbed)}
        if base != baseline and (comparisons := comparison_rows(pair, base)):
            print()
            print(write_comparisons(comparisons, out, progress, base, f"comparisons-{base}"))
    if args.at and (at_rows := at_steps_rows(runs, [int(x) for x in args.at])):
        print()
        print(write_at_steps(at_rows, out))
    summaries = [aggregates(runs, methods, out, args.reps, progress)]
    if args.aggregate_at:
        summaries.append(aggregates(runs, methods, out, args.reps, progress, [int(x) for x in args.aggregate_at]))
    for summary in filter(None, summaries):
        print()
        print(summary)
    written = sorted(p.name for p in out.iterdir() if before.get(p.name) != p.stat().st_mtime_ns)
    print(f"\n[plot] wrote {', '.join(written)} to {out}")
    # a file of an earlier run with other options (at_steps.md without --at now) would pass for this run's
    stale = sorted(p.name for p in out.iterdir() if p.name not in written and is_plot_output(p.name))
    if stale:
        print(f"[plot] {out} also holds {', '.join(stale)} from an earlier run, not remade by this one: "
              "delete them if they no longer apply", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
