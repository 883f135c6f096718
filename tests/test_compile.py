"""The default path: the minibatch step compiled by torch.compile, with an eager fallback that says why, a cache
that spares the next job the compilation, and the eager step's numbers up to float rounding."""

import contextlib
import os
import shutil
import subprocess
import sys

import pytest

from conftest import ONE_RUN, ROOT, SMALL, load_script, metrics, read_scalars, run_dirs, run_script, train_in_process

DEFAULT = [flag for flag in SMALL if flag != "--no-compile"]  # SMALL on the default, compiled path
FLAGS = ["--env-id", "Pendulum-v1", "--total-timesteps", "384", *DEFAULT]  # three iterations


def run(script, cwd, *flags, env=None):
    """A run of `script` in cwd: (its stdout, its scalars)."""
    cwd.mkdir(parents=True, exist_ok=True)
    result = run_script(script, *ONE_RUN.get(script, []), *FLAGS, *flags, cwd=cwd, env=env)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-3000:]
    (run_dir,) = run_dirs(cwd / "runs")
    return result.stdout, metrics(read_scalars(run_dir))


@pytest.fixture(scope="module")
def shared(tmp_path_factory):
    """The runs that several tests here read, each made once (a compiled run costs seconds of compilation):
    shared("pair", script, *flags) is two runs of a script on the default path, with the default compile cache as
    a user's runs have it, but RPO's pair (the cache test's) with an empty cache of its own: its first job compiles
    from scratch, the second loads; shared("eager", script, *flags) is one --no-compile run."""
    made = {}

    def get(kind, script, *flags):
        if (kind, script, flags) not in made:
            folder = tmp_path_factory.mktemp(kind)
            if kind == "pair":
                cache = folder / "cache" if (script, flags) == ("rpo_continuous.py", ()) else None
                env = {"TORCHINDUCTOR_CACHE_DIR": str(cache)} if cache else None
                made[kind, script, flags] = (cache, run(script, folder / "a", *flags, env=env),
                                             run(script, folder / "b", *flags, env=env))
            else:
                made[kind, script, flags] = run(script, folder, *flags, "--no-compile")
        return made[kind, script, flags]

    return get


def compiled(out):
    """Whether the run's first "update step:" line says it compiled (not the eager fallback)."""
    return [line for line in out.splitlines() if line.startswith("update step:")][0].startswith(
        "update step: compiled in ")


@pytest.mark.parametrize("script, flags", [("ppo_continuous.py", []), ("rpo_continuous.py", []),
                                           ("rpo_anneal.py", []), ("ppo_entropy_sweep.py", []),
                                           ("rad_drac_ppo.py", []), ("rad_drac_ppo.py", ["--method", "drac"])])
def test_the_default_path_compiles_and_a_seed_repeats_its_run(script, flags, shared):
    _, (first_out, first), (second_out, second) = shared("pair", script, *flags)
    assert compiled(first_out) and compiled(second_out), first_out + second_out
    assert first == second


def test_the_next_job_loads_the_compiled_step_from_the_cache(shared):
    cache, (first_out, first), (second_out, second) = shared("pair", "rpo_continuous.py")
    assert compiled(first_out) and f"(saved in the cache {cache};" in first_out, first_out
    assert compiled(second_out) and f"(loaded from the cache {cache};" in second_out, second_out
    assert first == second


@pytest.mark.parametrize("why", ["no compiler", "compiling fails"])
def test_eager_fallback_says_why_and_runs_the_eager_step(why, tmp_path, shared):
    """Without a C++ compiler, or when compiling raises at the first call, the run says so in one line and goes
    on eager from that same step: its numbers are bitwise a --no-compile run's."""
    if why == "no compiler":  # a PATH with no compiler on it
        (tmp_path / "bin").mkdir()
        env, expected = {"PATH": str(tmp_path / "bin"), "CXX": ""}, "update step: eager, as torch.compile needs a C++"
    else:  # a compiler that fails, and an empty cache, so that inductor has to call it
        env = {"CXX": shutil.which("false"), "TORCHINDUCTOR_CACHE_DIR": str(tmp_path / "cache")}
        expected = "update step: eager, as compiling failed (InductorError: InvalidCxxCompiler: "
    out, fallback = run("rpo_continuous.py", tmp_path / "fallback", env=env)
    lines = [line for line in out.splitlines() if line.startswith("update step:")]
    assert len(lines) == 1 and lines[0].startswith(expected), out
    _, eager = shared("eager", "rpo_continuous.py")
    assert fallback == eager


def test_compiled_run_does_not_recompile_as_alpha_anneals(tmp_path):
    result = run_script("rpo_anneal.py", "--env-id", "Pendulum-v1", "--total-timesteps", "640", *DEFAULT,
                        cwd=tmp_path, env={"TORCH_LOGS": "recompiles"})
    assert result.returncode == 0, result.stderr[-3000:]
    # the learning rate is a tensor input: a new rate compiles nothing. Alpha takes five values: its first change
    # makes it a variable of the graph (dynamo's automatic dynamic), its reaching 0 removes the perturbation
    assert result.stderr.count("Recompiling function update_step") <= 2, result.stderr[-3000:]
    assert "lr ==" not in result.stderr, result.stderr[-3000:]
    (run_dir,) = run_dirs(tmp_path / "runs")
    assert [v for _, v in read_scalars(run_dir)["charts/rpo_alpha"]] == pytest.approx([0.5, 0.375, 0.25, 0.125, 0])


@pytest.mark.parametrize("script, flags", [("rpo_continuous.py", []), ("rad_drac_ppo.py", ["--method", "drac"])])
def test_compiled_step_is_the_eager_step(script, flags, shared):
    """Compiling changes the speed, not the update: the same losses up to float rounding (RPO's z and DrAC's
    draws come from the same generators). The runs: FLAGS (three iterations), compiled (the first of the pair
    above) and --no-compile."""
    _, eager = shared("eager", script, *flags)
    _, (out, compiled_run), _ = shared("pair", script, *flags)
    assert compiled(out), out
    tags = ["losses/value_loss", "losses/policy_loss", "losses/entropy"]
    tags += ["losses/drac_policy", "losses/drac_value"] if "drac" in flags else []
    for tag in tags:
        assert len(eager[tag]) == 3, tag
        assert [v for _, v in compiled_run[tag]] == pytest.approx([v for _, v in eager[tag]], rel=1e-4, abs=1e-6), tag
    returns = [[v for _, v in run["charts/episodic_return"]] for run in (eager, compiled_run)]
    assert len(returns[0]) == 1 and returns[1] == pytest.approx(returns[0], rel=1e-4)


def test_a_recompile_that_fails_falls_back_to_eager_and_the_run_goes_on(tmp_path, monkeypatch, capsys):
    """rpo_anneal recompiles when alpha first changes: a compiler that breaks after the first compile (the first
    graph from a shared cache, say, on a node whose compiler fails) must not end the run. That call and the rest
    run eager, said in the same one line, and the run's losses are the eager run's up to float rounding."""
    import torch

    from conftest import load_script, train_in_process

    module = load_script("rpo_anneal.py")
    monkeypatch.setenv("TORCHINDUCTOR_CACHE_DIR", str(tmp_path / "cache"))  # empty: every graph is compiled here
    real_compile, calls = torch.compile, []
    broken = contextlib.ExitStack()  # torch's own patch of its config, undone after the run

    def compile_then_break(fn, **kwargs):
        compiled = real_compile(fn, **kwargs)

        def call(*inputs):
            result = compiled(*inputs)
            if not calls:  # the first graph is built: from now on the C++ compiler fails
                broken.enter_context(torch._inductor.config.patch({"cpp.cxx": (shutil.which("false"),)}))
            calls.append(1)
            return result

        return call

    monkeypatch.setattr(torch, "compile", compile_then_break)
    fields = dict(total_timesteps=384, num_steps=128, num_minibatches=4, update_epochs=2)
    with broken:
        run_dir = train_in_process(module, tmp_path / "fallback", **fields, compile=True)
    lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith("update step:")]
    assert len(lines) == 2 and lines[0].startswith("update step: compiled in "), lines
    assert lines[1].startswith("update step: eager, as compiling failed (InductorError: "), lines
    assert len(calls) == 2 * 4  # the first iteration's minibatches ran compiled, the recompile's call none of it
    monkeypatch.setattr(torch, "compile", real_compile)
    eager_dir = train_in_process(module, tmp_path / "eager", **fields, compile=False)
    fallback, eager = metrics(read_scalars(run_dir)), metrics(read_scalars(eager_dir))
    for tag in ("losses/value_loss", "losses/policy_loss", "losses/entropy", "charts/rpo_alpha"):
        assert len(fallback[tag]) == 3, tag
        assert [v for _, v in fallback[tag]] == pytest.approx([v for _, v in eager[tag]], rel=1e-4, abs=1e-6), tag


FIELDS = dict(total_timesteps=384, num_steps=128, num_minibatches=4, update_epochs=2)  # three iterations, in-process
LOSSES = ("losses/value_loss", "losses/policy_loss", "losses/entropy")


def fallback_lines(capsys):
    """The run's "update step:" lines, and that exactly one of them is the fallback's."""
    lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith("update step:")]
    assert sum(line.startswith("update step: eager, as compiling failed (") for line in lines) == 1, lines
    return lines


def assert_eager_numbers(module, run_dir, tmp_path, tags=LOSSES):
    """The fallback run's losses are a --no-compile run's, up to float rounding."""
    eager_dir = train_in_process(module, tmp_path / "eager", **FIELDS, compile=False)
    fallback, eager = metrics(read_scalars(run_dir)), metrics(read_scalars(eager_dir))
    for tag in tags:
        assert len(fallback[tag]) == 3, tag
        assert [v for _, v in fallback[tag]] == pytest.approx([v for _, v in eager[tag]], rel=1e-4, abs=1e-6), tag


def test_the_recompile_limit_falls_back_to_eager_and_the_run_goes_on(tmp_path, monkeypatch, capsys):
    """With fullgraph=True, hitting dynamo's recompile limit raises FailOnRecompileLimitHit, a plain Exception
    (not a TorchDynamoException): rpo_anneal's alpha change recompiles, at a limit of 1 that call and the rest run
    eager, said in the one line, and the run goes on to the eager run's numbers."""
    import torch

    module = load_script("rpo_anneal.py")
    with torch._dynamo.config.patch(recompile_limit=1):  # the first graph only: its recompile fails
        run_dir = train_in_process(module, tmp_path / "fallback", **FIELDS, compile=True)
    lines = fallback_lines(capsys)
    assert len(lines) == 2 and lines[0].startswith("update step: compiled in "), lines
    assert lines[1].startswith("update step: eager, as compiling failed (FailOnRecompileLimitHit: "), lines
    assert_eager_numbers(module, run_dir, tmp_path, LOSSES + ("charts/rpo_alpha",))


def test_a_step_dynamo_cannot_trace_falls_back_to_eager(tmp_path, monkeypatch, capsys):
    """An Agent changed with Python control flow on a tensor's value (.item()) cannot be one graph: the first call
    says so in the one line and the run trains eager, as --no-compile does."""
    module = load_script("rpo_continuous.py")

    class ItemAgent(module.Agent):
        def get_dist(self, x, perturb=False):
            dist = super().get_dist(x, perturb)
            if perturb and dist.loc.abs().max().item() > 1e30:  # never true: eager's numbers are the Agent's
                raise AssertionError("unreachable")
            return dist

    monkeypatch.setattr(module, "Agent", ItemAgent)
    run_dir = train_in_process(module, tmp_path / "fallback", **FIELDS, compile=True)
    (line,) = fallback_lines(capsys)
    assert line.startswith("update step: eager, as compiling failed ("), line
    assert_eager_numbers(module, run_dir, tmp_path)


class BackendBug(Exception):
    """An exception type of a backend's own."""


@pytest.mark.parametrize("error, at", [(IndexError, 1), (IndexError, 2), (BackendBug, 1), (BackendBug, 2)])
def test_a_backend_that_raises_any_exception_falls_back_to_eager(error, at, tmp_path, monkeypatch, capsys):
    """A backend (here dynamo's eager one, so that nothing is compiled for seconds) that raises at its first
    compile, or at rpo_anneal's recompile as alpha changes, whatever the exception's type (an IndexError leaves
    dynamo unwrapped): that call and the rest run eager, said in the one line, and the run goes on."""
    import torch

    module = load_script("rpo_anneal.py")
    real_compile, compiles = torch.compile, []

    def failing_backend(gm, example_inputs):
        compiles.append(1)
        if len(compiles) == at:
            raise error(f"backend fails at compile {at}")
        return gm.forward

    monkeypatch.setattr(torch, "compile", lambda fn, **kwargs: real_compile(fn, **kwargs, backend=failing_backend))
    run_dir = train_in_process(module, tmp_path / "fallback", **FIELDS, compile=True)
    lines = fallback_lines(capsys)
    assert len(lines) == at and lines[-1].startswith("update step: eager, as compiling failed ("), lines
    assert f"backend fails at compile {at}" in lines[-1] or "BackendCompilerFailed" in lines[-1], lines
    assert len(compiles) == at
    monkeypatch.setattr(torch, "compile", real_compile)
    assert_eager_numbers(module, run_dir, tmp_path, LOSSES + ("charts/rpo_alpha",))


@pytest.mark.parametrize("change, error, message", [
    ("dim", IndexError, "Dimension out of range"),
    ("broadcast", RuntimeError, "must match the size of tensor"),
])
def test_an_error_of_the_step_itself_is_raised(change, error, message, tmp_path, monkeypatch, capsys):
    """A changed Agent whose update is wrong (a shape error) fails the trace: the fallback's eager call of the same
    minibatch raises the genuine error, as eager raises it (not dynamo's wrapping of it), and the run stops."""
    import torch

    module = load_script("rpo_continuous.py")

    class BrokenAgent(module.Agent):
        def get_dist(self, x, perturb=False):
            dist = super().get_dist(x, perturb)
            if perturb:  # the update only: the rollout acts as the Agent does
                loc = dist.loc.sum(dim=5) if change == "dim" else dist.loc + torch.zeros(3, 7)
                return self.dist(loc, dist.scale, validate_args=False)
            return dist

    monkeypatch.setattr(module, "Agent", BrokenAgent)
    with pytest.raises(error, match=message) as raised:
        train_in_process(module, tmp_path, **FIELDS, compile=True)
    assert raised.type is error, raised.type  # eager's own exception


def test_running_out_of_memory_is_not_a_compile_failure(monkeypatch, capsys):
    """A compiled step that runs out of memory (a GPU's, say) may have written part of its in-place update: it is
    raised, not retried eager under "compiling failed"."""
    import torch

    from conftest import load_script

    module = load_script("rpo_continuous.py")

    def out_of_memory(*inputs):
        raise torch.OutOfMemoryError("CUDA out of memory")

    monkeypatch.setattr(torch, "compile", lambda fn, **kwargs: out_of_memory)
    eager_calls = []
    step = module.compile_step(lambda *inputs: eager_calls.append(inputs), True)
    with pytest.raises(torch.OutOfMemoryError):
        step(1)
    assert eager_calls == [] and "eager" not in capsys.readouterr().out


CONFIG_TESTS = '''
import torch._dynamo.config, torch._inductor.config

def test_sets_an_entry():
    torch._dynamo.config.recompile_limit = 1

def test_deletes_an_entry():
    del torch._inductor.config.cpp.cxx

def test_monkeypatches_an_entry(monkeypatch):
    monkeypatch.setattr(torch._dynamo.config, "cache_size_limit", 3)

def test_after_them_the_configuration_is_torchs_own():
    assert (torch._dynamo.config.recompile_limit, torch._inductor.config.cpp.cxx) == ({limit!r}, {cxx!r})
    assert torch._dynamo.config.cache_size_limit == {cache!r}

def test_the_scripts_compile_settings_are_allowed():
    torch._dynamo.config.specialize_float = False
    torch._inductor.config.fallback_random = True

def test_torchs_own_patch_restores():
    with torch._dynamo.config.patch(recompile_limit=1), torch._inductor.config.patch({{"cpp.cxx": ("false",)}}):
        pass
'''


def test_the_config_check_fails_a_test_that_leaves_torchs_configuration_changed_or_deleted(tmp_path):
    """conftest's check, on a suite of its own (conftest loaded as a plugin): a test that sets an entry, deletes one,
    or monkeypatches one (pytest 9.2 deletes it at the undo; older pytests restore it) errs at its teardown, naming
    the entry, and the next test reads torch's own values; the scripts' compile settings and torch's own patch
    pass."""
    import torch._dynamo.config
    import torch._inductor.config

    (tmp_path / "test_inner.py").write_text(CONFIG_TESTS.format(
        limit=torch._dynamo.config.recompile_limit, cxx=torch._inductor.config.cpp.cxx,
        cache=torch._dynamo.config.cache_size_limit))
    result = subprocess.run([sys.executable, "-m", "pytest", "-q", "-rA", "-p", "conftest", "-p", "no:cacheprovider",
                             "-p", "no:xdist", "test_inner.py"], cwd=tmp_path, capture_output=True, text=True,
                            env={**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT / "tests"), str(ROOT)]),
                                 "COLUMNS": "1000"},  # the summary's lines whole
                            timeout=300)
    lines = result.stdout.splitlines()

    def outcome(test):
        return [line.split(" ", 1)[0] for line in lines if line.endswith(f"::{test}") or f"::{test} - " in line]

    errors = "\n".join(line for line in lines if line.startswith("ERROR"))
    assert outcome("test_sets_an_entry") == ["PASSED", "ERROR"], result.stdout[-3000:]
    assert "torch._dynamo.config.recompile_limit: 8 -> 1" in errors, errors
    assert outcome("test_deletes_an_entry") == ["PASSED", "ERROR"], result.stdout[-3000:]
    assert "torch._inductor.config.cpp.cxx: (None, 'g++') -> '<missing" in errors, errors
    if "cache_size_limit" in errors:  # pytest 9.2 and newer
        assert "torch._dynamo.config.cache_size_limit: 8 -> '<missing" in errors, errors
    for test in ("test_after_them_the_configuration_is_torchs_own", "test_the_scripts_compile_settings_are_allowed",
                 "test_torchs_own_patch_restores", "test_monkeypatches_an_entry"):
        assert outcome(test)[0] == "PASSED", (test, result.stdout[-3000:])
    assert len(errors.splitlines()) == 2 + ("cache_size_limit" in errors), errors
