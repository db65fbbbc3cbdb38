"""Every shipped policy loads against the sensing its metadata names and acts finitely, and
every shipped recipe is the committed spec of the same name (up to comments and number
spelling), so `recipe.toml` and `train/<name>.toml` cannot drift apart."""

import tomllib
from pathlib import Path

import pytest
import torch

from gpg_mujoco.observation import ObservationLayout
from gpg_mujoco.policy import load_policy
from gpg_mujoco.tasks import trained_world

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = sorted(p.parent for p in (ROOT / "assets" / "policies").glob("*/policy.pt"))


def test_the_default_policies_are_shipped():
    names = {p.name for p in SHIPPED}
    assert {"transfer_free_goals", "transfer_free_goals_crowd_push",
            "transfer_free_goals_crowd_ttc"} <= names


@pytest.mark.parametrize("folder", SHIPPED, ids=[p.name for p in SHIPPED])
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
