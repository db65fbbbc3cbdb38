"""Every shipped policy (and every experiment's) loads against the sensing its metadata names
and acts finitely, and every shipped policy was trained by the committed spec of its name:
the curriculum policy.pt carries is `train/<name>.toml`'s, field for field."""

import json
from pathlib import Path

import pytest
import torch

from gpg_mujoco.gpg.policy import load_policy
from gpg_mujoco.gpg.training import load_spec, spec_diff
from gpg_mujoco.sim.observation import ObservationLayout
from gpg_mujoco.tasks import trained_world

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = sorted(p.parent for p in (ROOT / "assets" / "policies").glob("*/policy.pt"))
EXPERIMENTS = sorted(p.parent for p in (ROOT / "experiments").glob("*/policies/*/policy.pt"))
# What a user needs: the paper's nine settings, Table 1's policy, the default transfer
# policy, the GPG+VO one, the one with goal claims and the 3-D one. Everything else lives
# under experiments/.
USER_POLICIES = {f"{s}_{n}" for s in ("single_integrator", "point_mass", "obstacles")
                 for n in (3, 5, 10)} | {"table1_line_to_circle", "transfer_free_goals",
                                         "transfer_free_goals_crowd_push",
                                         "transfer_free_goals_claims",
                                         "transfer_free_goals_3d_claims",
                                         "transfer_free_goals_3d"}


def trained_as(folder: Path) -> str:
    """The shipped policy whose recipe trained these weights: the folder's own, or, for a
    policy shipped under other sensing (train/ship_sensing.py), its source's."""
    return json.loads((folder / "metadata.json").read_text()).get("weights_of", folder.name)


def test_the_shipped_policies_are_the_ones_users_need():
    assert {p.name for p in SHIPPED} == USER_POLICIES
    assert EXPERIMENTS and not {p.name for p in EXPERIMENTS} & USER_POLICIES
    for folder in SHIPPED:    # provenance and the reproduce command ship with each
        meta = json.loads((folder / "metadata.json").read_text())
        source = trained_as(folder)
        if source == folder.name:
            assert meta["reproduce_train"].startswith(
                f"gpg-mujoco train train/{folder.name}.toml")
        else:   # the source's weights, unchanged, under other sensing
            assert (folder.parent / source).is_dir()
            assert meta["reproduce_train"].startswith(
                f"python train/ship_sensing.py {source} --name {folder.name}")
            mine = torch.load(folder / "policy.pt", map_location="cpu", weights_only=False)
            theirs = torch.load(folder.parent / source / "policy.pt", map_location="cpu",
                                weights_only=False)
            assert all(torch.equal(mine["state_dict"][k], v)
                       for k, v in theirs["state_dict"].items())
        assert not (folder / "recipe.toml").exists()  # one copy of a recipe: train/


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


@pytest.mark.parametrize("folder", SHIPPED, ids=[p.name for p in SHIPPED])
def test_shipped_policy_was_trained_by_its_committed_spec(folder):
    saved = torch.load(folder / "policy.pt", map_location="cpu",
                       weights_only=False)["metadata"]["spec"]
    spec = [s.to_dict() for s in load_spec(ROOT / "train" / f"{trained_as(folder)}.toml")]
    assert spec_diff(saved, spec) == []
