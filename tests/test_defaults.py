"""Every script's defaults are the paper's Table 2, and the fields the scripts share agree."""

import dataclasses

import pytest

from benchmarks.common import BATCHED
from conftest import SCRIPTS, load_script

TABLE_2 = {
    "num_steps": 2048,  # number of rollout steps
    "learning_rate": 3e-4,
    "gamma": 0.99,
    "gae_lambda": 0.95,
    "num_minibatches": 32,
    "update_epochs": 10,
    "norm_adv": True,  # advantages normalization
    "clip_coef": 0.2,  # surrogate clipping coefficient
    "clip_vloss": True,
    "vf_coef": 0.5,
}
COMMON = {"seed": 1, "num_envs": 1, "total_timesteps": 1_000_000, "env_id": "HalfCheetah-v4", "dist": "normal",
          "torch_deterministic": True, "cuda": True, "track": False, "capture_video": False, "anneal_lr": True,
          "ent_coef": 0.0, "max_grad_norm": 0.5, "target_kl": None, "bootstrap_truncated": False}
RPO_ALPHA = {"ppo_continuous.py": 0.0, "rpo_continuous.py": 0.5, "rpo_anneal.py": 0.5,
             "ppo_entropy_sweep.py": 0.0, "rad_drac_ppo.py": 0.0}


def test_table_2_defaults(script):
    args = load_script(script).Args()
    for field, value in {**TABLE_2, **COMMON}.items():
        assert getattr(args, field) == value, (script, field)
    assert args.rpo_alpha == RPO_ALPHA[script]
    assert args.exp_name == script[: -len(".py")]


# rpo_continuous_batched.py's source: CleanRL's cleanrl/ppo_continuous_action_isaacgym/ppo_continuous_action_isaacgym.py
# (commit 14344d7), whose parse_args defaults are these; its networks are two hidden layers of 256. Where the script
# departs from it, on purpose: total_timesteps (the paper's figure 8 runs 100M; CleanRL's default is 30M).
CLEANRL_ISAACGYM = {"learning_rate": 0.0026, "num_envs": 4096, "num_steps": 16, "anneal_lr": False, "gamma": 0.99,
                    "gae_lambda": 0.95, "num_minibatches": 2, "update_epochs": 4, "norm_adv": True, "clip_coef": 0.2,
                    "clip_vloss": False, "ent_coef": 0.0, "vf_coef": 2.0, "max_grad_norm": 1.0, "target_kl": None,
                    "hidden": 256, "seed": 1, "torch_deterministic": True, "cuda": True, "track": False,
                    "dist": "normal"}


def test_the_batched_defaults_are_cleanrls_isaacgym_settings():
    """Not Table 2's (IsaacGym's batches of 4,096 worlds x 16 steps are another regime): CleanRL's IsaacGym PPO's,
    which the paper's figure 8 ran; RPO at the paper's alpha, the paper's 100M steps."""
    args = load_script(BATCHED).Args()
    for field, value in CLEANRL_ISAACGYM.items():
        assert getattr(args, field) == value, field
    assert (args.rpo_alpha, args.total_timesteps) == (0.5, 100_000_000)


def test_runtime_fields_are_computed():
    module = load_script("ppo_continuous.py")
    args = module.check_args(module.Args())
    assert (args.batch_size, args.minibatch_size, args.num_iterations) == (2048, 64, 1_000_000 // 2048)


def test_every_field_is_documented(script):
    lines = open(load_script(script).__file__).read().splitlines()
    for field in dataclasses.fields(load_script(script).Args):
        line = next(i for i, text in enumerate(lines) if text.strip().startswith(f"{field.name}:"))
        # tyro's help: the comment on the field's line, or a docstring under it
        assert "  # " in lines[line] or lines[line + 1].strip().startswith('"""'), (script, field.name)


def test_scripts_share_their_fields():
    fields = {s: [f.name for f in dataclasses.fields(load_script(s).Args)] for s in SCRIPTS}
    base = set(fields["ppo_continuous.py"])
    for s, names in fields.items():
        assert base <= set(names), (s, base - set(names))


def test_help_lists_rpo_alpha_and_dist_first(script, capsys):
    """The README's reading order: --help shows RPO's alpha and the distribution before the other Table 2 fields."""
    import pytest
    import tyro

    with pytest.raises(SystemExit):
        tyro.cli(load_script(script).Args, args=["--help"])
    flags = [w for w in capsys.readouterr().out.split() if w.startswith("--") and w.strip("-") and w != "--help"]
    assert flags[:3] == ["--rpo-alpha", "--dist", "--env-id"], flags[:5]


@pytest.mark.parametrize("name", [*SCRIPTS, BATCHED])
def test_the_resumable_changes_are_the_script_s_flags(name):
    """--resume's list of the flags that may change names only fields of the script's own Args."""
    module = load_script(name)
    assert module.RESUMABLE_CHANGES - {f.name for f in dataclasses.fields(module.Args)} == set()
