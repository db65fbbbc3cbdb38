"""Every shipped policy (and every experiment's) loads against the sensing its metadata names
and acts finitely, and every shipped recipe is the committed spec of the same name (up to
comments and number spelling), so `recipe.toml` and `train/<name>.toml` cannot drift apart."""

import tomllib
from pathlib import Path

import pytest
import torch

from gpg_mujoco.observation import ObservationLayout
from gpg_mujoco.policy import load_policy
from gpg_mujoco.tasks import trained_world

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = sorted(p.parent for p in (ROOT / "assets" / "policies").glob("*/policy.pt"))
EXPERIMENTS = sorted(p.parent for p in (ROOT / "experiments").glob("*/policies/*/policy.pt"))
# What a user needs: the paper's nine settings, Table 1's policy, the default transfer
# policy, the GPG+VO one and the 3-D one. Everything else lives under experiments/.
USER_POLICIES = {f"{s}_{n}" for s in ("single_integrator", "point_mass", "obstacles")
                 for n in (3, 5, 10)} | {"table1_line_to_circle", "transfer_free_goals",
                                         "transfer_free_goals_crowd_push",
                                         "transfer_free_goals_3d"}


def test_the_shipped_policies_are_the_ones_users_need():
    assert {p.name for p in SHIPPED} == USER_POLICIES
    assert EXPERIMENTS and not {p.name for p in EXPERIMENTS} & USER_POLICIES
    for folder in SHIPPED:    # recipe, provenance and the reproduce command ship with each
        assert (folder / "recipe.toml").is_file() and (folder / "metadata.json").is_file()


@pytest.mark.parametrize("folder", SHIPPED + EXPERIMENTS,
                         ids=[p.name for p in SHIPPED + EXPERIMENTS])
def test_shipped_policy_loads_on_its_sensing_and_acts(folder):
    _, ckpt = load_policy(folder / "policy.pt")
    layout = ObservationLayout.from_config(trained_world(ckpt["metadata"]))
    policy, _ = load_policy(folder / "policy.pt", expected_obs_dim=layout.size,
                            expected_layout=layout.to_dict())
    n = 4
    features = torch.randn(1, n, layout.size, generator=torch.Generator().manual_seed(0))
    graph = torch.arange(n).view(1, n, 1).repeat(1, 1, 2)
    with torch.no_grad():
        action = policy(features, graph)
    assert action.shape == (1, n, layout.dim) and torch.isfinite(action).all()


@pytest.mark.parametrize("folder", [p for p in SHIPPED if (p / "recipe.toml").exists() and (
    ROOT / "train" / f"{p.name}.toml").exists()], ids=lambda p: p.name)
def test_shipped_recipe_is_the_committed_spec(folder):
    shipped = tomllib.loads((folder / "recipe.toml").read_text())
    committed = tomllib.loads((ROOT / "train" / f"{folder.name}.toml").read_text())
    assert shipped == committed
