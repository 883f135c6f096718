"""A run in pieces: --stop-after trains on the schedule of --total-timesteps and stops cleanly; --resume goes on.

A run continued in two pieces is, step for step, the run straight through on the schedule's axes (every
per-iteration tag at the same steps, the same learning rate and alpha at each). The first piece is the straight
run's first part exactly (losses, returns, everything logged). What differs after the resume is what a resume
always changes: the environments are reseeded, so new episodes start at the resume and the losses and returns
that follow are another draw."""

import json

import numpy as np
import pytest

from benchmarks.common import BATCHED
from conftest import ONE_RUN, SMALL, load_script, read_scalars, run_dirs, run_script

ITERATIONS, STOP, STOPPED_AT = 8, 400, 512  # 128 steps an iteration: --stop-after 400 ends after iteration 4
GYM_RUN = ["--env-id", "Pendulum-v1", "--total-timesteps", str(128 * ITERATIONS), "--checkpoint-every", "3", *SMALL]
BATCHED_RUN = ["--env-id", "Cartpole", "--engine", "mujoco", "--num-envs", "8", "--num-steps", "16", "--hidden", "16",
               "--update-epochs", "1", "--total-timesteps", str(128 * ITERATIONS), "--checkpoint-every", "3",
               "--no-compile"]
PER_EPISODE = ("charts/episodic_return", "charts/episodic_length")


def run_of(script, cwd, *flags):
    flags = [*ONE_RUN.get(script, []), *(BATCHED_RUN if script == BATCHED else GYM_RUN), *flags]
    cwd.mkdir(parents=True, exist_ok=True)
    result = run_script(script, *flags, cwd=cwd)
    assert result.returncode == 0, result.stderr[-3000:]
    return result


def status_of(run_dir):
    return json.loads((run_dir / "status.json").read_text())


@pytest.mark.parametrize("script", ["ppo_continuous.py", "rpo_anneal.py", "ppo_entropy_sweep.py", "rad_drac_ppo.py",
                                    BATCHED])
def test_two_pieces_are_the_run_straight_through(script, tmp_path):
    run_of(script, tmp_path / "straight")
    (straight_dir,) = run_dirs(tmp_path / "straight" / "runs")
    straight = read_scalars(straight_dir)

    first = run_of(script, tmp_path / "pieces", "--stop-after", str(STOP))
    (run_dir,) = run_dirs(tmp_path / "pieces" / "runs")
    assert f"stopped at step {STOPPED_AT} of {128 * ITERATIONS}" in first.stdout and "--resume" in first.stdout
    status = status_of(run_dir)
    assert (status["state"], status["global_step"], status["total_timesteps"]) == ("stopped_early", STOPPED_AT,
                                                                                   128 * ITERATIONS)
    checkpoint = load_script("ppo_continuous.py").load_file(run_dir / "checkpoint.pt")
    assert (checkpoint["iteration"], checkpoint["finished"]) == (4, False)
    piece = read_scalars(run_dir)
    for tag, points in straight.items():  # the first piece is the straight run's first part, exactly
        if tag != "charts/SPS":
            assert piece[tag] == [(s, v) for s, v in points if s <= STOPPED_AT], tag

    again = run_script(script, *ONE_RUN.get(script, []), "--resume", str(run_dir), "--stop-after", str(STOP),
                       cwd=tmp_path / "pieces")  # a rerun of the same piece has nothing to do
    assert again.returncode == 0 and "nothing to do" in again.stdout, again.stderr[-3000:]
    assert read_scalars(run_dir) == piece

    rest = run_script(script, *ONE_RUN.get(script, []), "--resume", str(run_dir), cwd=tmp_path / "pieces")
    assert rest.returncode == 0, rest.stderr[-3000:]
    assert run_dirs(tmp_path / "pieces" / "runs") == [run_dir] and "finished" in rest.stdout
    whole = read_scalars(run_dir)
    assert set(whole) == set(straight)
    for tag, points in straight.items():
        if tag not in PER_EPISODE:  # every per-iteration tag on the same axis, each step once
            assert [s for s, _ in whole[tag]] == [s for s, _ in points] == [128 * i for i in range(1, ITERATIONS + 1)]
    for tag in ("charts/learning_rate", "charts/rpo_alpha"):  # one schedule: the straight run's
        assert whole[tag] == straight[tag], tag
    assert np.allclose([v for _, v in whole["charts/learning_rate"]],
                       [straight["charts/learning_rate"][0][1] * (1 - i / ITERATIONS) for i in range(ITERATIONS)]
                       if script != BATCHED else [0.0026] * ITERATIONS, rtol=1e-6)
    status = status_of(run_dir)
    assert (status["state"], status["global_step"], status["stop_after"]) == ("finished", 128 * ITERATIONS, None)


def test_a_larger_stop_after_extends_and_every_coefficient_of_the_entropy_sweep_stops(tmp_path):
    """Each coefficient's run stops at --stop-after; the resume of any of them extends the whole sweep."""
    flags = ["--ent-coefs", "0.0", "0.01"]
    first = run_of("ppo_entropy_sweep.py", tmp_path, *flags, "--stop-after", "200")
    runs = run_dirs(tmp_path / "runs")
    assert len(runs) == 2 and first.stdout.count("stopped at step 256 of 1024") == 2
    assert [status_of(r)["global_step"] for r in runs] == [256, 256]
    last_run = max(runs, key=lambda r: status_of(r)["args"]["ent_coef"])  # any run's resume goes on with the sweep
    second = run_script("ppo_entropy_sweep.py", *flags, "--resume", str(last_run), "--stop-after", "600", cwd=tmp_path)
    assert second.returncode == 0, second.stderr[-3000:]
    assert run_dirs(tmp_path / "runs") == runs  # the same two runs, each extended
    assert [(status_of(r)["state"], status_of(r)["global_step"]) for r in runs] == [("stopped_early", 640)] * 2
    for r in runs:
        assert [s for s, _ in read_scalars(r)["charts/learning_rate"]] == [128 * i for i in range(1, 6)]


def test_stop_after_must_be_positive(tmp_path):
    result = run_script("ppo_continuous.py", *GYM_RUN, "--stop-after", "0", cwd=tmp_path)
    assert result.returncode != 0 and result.stderr.strip().startswith("error: --stop-after must be >= 1")
    assert len(result.stderr.strip().splitlines()) == 1


def test_where_a_piece_ends(tmp_path):
    """--stop-after on an iteration's last step ends there, past the schedule's end is the whole run, a smaller one on
    a resume does nothing; a signal that reaches a piece's end leaves it whole; a lost status.json comes back from
    the checkpoint at the next resume."""
    run_of("ppo_continuous.py", tmp_path, "--stop-after", "256")
    (run_dir,) = run_dirs(tmp_path / "runs")
    assert (status_of(run_dir)["state"], status_of(run_dir)["global_step"]) == ("stopped_early", 256)
    (run_dir / "status.json").unlink()  # as if killed between the checkpoint's write and its own
    smaller = run_script("ppo_continuous.py", "--resume", str(run_dir), "--stop-after", "100", cwd=tmp_path)
    assert smaller.returncode == 0 and "nothing to do" in smaller.stdout
    assert (status_of(run_dir)["state"], status_of(run_dir)["global_step"]) == ("stopped_early", 256)
    past = run_script("ppo_continuous.py", "--resume", str(run_dir), "--stop-after", "10000000", cwd=tmp_path)
    assert past.returncode == 0 and "finished" in past.stdout, past.stderr[-3000:]
    assert (status_of(run_dir)["state"], status_of(run_dir)["global_step"]) == ("finished", 128 * ITERATIONS)
    assert [s for s, _ in read_scalars(run_dir)["charts/learning_rate"]] == [128 * i for i in range(1, ITERATIONS + 1)]


def test_a_signal_in_a_piece_s_last_update_leaves_the_piece_whole(tmp_path, monkeypatch):
    """SIGTERM while the piece's last iteration updates: the checkpoint is that iteration's and status.json says
    stopped_early (so a sweep counts the piece done), not interrupted."""
    import signal

    from conftest import args_in

    module = load_script("ppo_continuous.py")
    adam_step, calls = module.adam_step, []

    def signalling_adam_step(*inputs, **kwargs):
        calls.append(1)
        if len(calls) == 3 * 4 + 1:  # the 4th iteration's first minibatch (4 minibatches, 1 epoch an iteration)
            signal.raise_signal(signal.SIGTERM)
        return adam_step(*inputs, **kwargs)

    monkeypatch.setattr(module, "adam_step", signalling_adam_step)
    args = args_in(module, tmp_path, total_timesteps=128 * ITERATIONS, num_steps=128, num_minibatches=4,
                   update_epochs=1, stop_after=STOP)
    with pytest.raises(SystemExit) as stopped:
        module.train(args)
    assert stopped.value.code == module.EXIT_INTERRUPTED
    (run_dir,) = run_dirs(tmp_path / "runs")
    assert (status_of(run_dir)["state"], status_of(run_dir)["iteration"]) == ("stopped_early", 4)
