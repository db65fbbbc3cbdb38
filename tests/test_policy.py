"""Tests of the GPG graph policy, the MLP baseline and policy checkpoints."""

from __future__ import annotations

import math

import pytest
import torch

from gpg_mujoco.gpg.policy import (
    GraphFilter,
    GraphPolicy,
    MLPPolicy,
    PolicyConfig,
    build_policy,
    load_policy,
    save_policy,
    widen_inputs,
)

torch.set_num_threads(1)

OBS, ACT = 6, 2


def knn_index(n: int, degree: int, generator: torch.Generator) -> torch.Tensor:
    """[N, degree+1] kNN index of random 2-D points; column 0 is the robot itself."""
    pos = torch.rand(n, 2, generator=generator)
    dist = torch.cdist(pos, pos)
    dist.fill_diagonal_(-1.0)  # self first
    return dist.argsort(dim=1)[:, : degree + 1]


def chain_index(n: int) -> torch.Tensor:
    """Path graph 0-1-...-(n-1): [self, left, right]; the ends repeat themselves."""
    i = torch.arange(n)
    return torch.stack([i, (i - 1).clamp(min=0), (i + 1).clamp(max=n - 1)], dim=1)


def dense_shift(neigh: torch.Tensor, n: int) -> torch.Tensor:
    """Row-normalised adjacency S (counts / D) of one episode's neighbour index."""
    s = torch.zeros(n, n, dtype=torch.float64)
    for i in range(n):
        for j in neigh[i].tolist():
            s[i, j] += 1.0 / neigh.shape[1]
    return s


def make(kind: str, seed: int = 0, **kw) -> torch.nn.Module:
    torch.manual_seed(seed)
    cfg = PolicyConfig(kind=kind, **{"hidden": (16, 16), "taps": 3, **kw})
    return build_policy(cfg, OBS, ACT)


# ------------------------------------------------------------------------------ config


def test_config_round_trip_and_validation() -> None:
    cfg = PolicyConfig(kind="mlp", hidden=[32, 8], taps=2, activation="elu", log_std_init=-1)
    assert cfg.hidden == (32, 8) and isinstance(cfg.log_std_init, float)
    d = cfg.to_dict()
    assert d["hidden"] == [32, 8]
    assert PolicyConfig.from_dict(d) == cfg
    bad = [
        ({"kind": "cnn"}, "kind"),
        ({"hidden": (0,)}, "hidden"),
        ({"hidden": 64}, "hidden"),
        ({"taps": 0}, "taps"),
        ({"taps": 1.5}, "taps"),
        ({"activation": "gelu"}, "activation"),
        ({"log_std_init": float("nan")}, "log_std_init"),
        ({"log_std_init": 5.0}, "log_std_init"),
    ]
    for kwargs, field in bad:
        with pytest.raises(ValueError, match=field):
            PolicyConfig(**kwargs)
    with pytest.raises(ValueError, match="unknown"):
        PolicyConfig.from_dict({"kind": "gnn", "tapz": 3})


# ------------------------------------------------------------------------------ graph filter


@pytest.mark.parametrize("deg", [2, 3])  # D = 3 divides first, D = 4 folds 1/D^k into the matmul
@pytest.mark.parametrize("fin,fout,taps", [(5, 7, 3), (7, 2, 3), (4, 4, 1), (6, 3, 4)])
def test_graph_filter_matches_dense_polynomial(fin: int, fout: int, taps: int, deg: int) -> None:
    """Both evaluation forms equal Z = sum_k S^k X H_k + b with dense S."""
    g = torch.Generator().manual_seed(1)
    b, n = 2, 9
    torch.manual_seed(2)
    filt = GraphFilter(fin, fout, taps).double()
    x = torch.randn(b, n, fin, generator=g, dtype=torch.float64)
    neigh = torch.stack([knn_index(n, deg, g) for _ in range(b)])
    offsets = (torch.arange(b) * n).view(b, 1, 1)
    out = filt(x.reshape(b * n, fin), (neigh + offsets).reshape(b * n, -1)).view(b, n, fout)
    w, bias = filt.linear.weight.detach(), filt.linear.bias.detach()
    for e in range(b):
        s = dense_shift(neigh[e], n)
        ref = bias.expand(n, fout).clone()
        sk = torch.eye(n, dtype=torch.float64)
        for k in range(taps):
            ref += sk @ x[e] @ w[:, k * fin:(k + 1) * fin].T
            sk = s @ sk
        torch.testing.assert_close(out[e].detach(), ref, atol=1e-10, rtol=1e-10)


def test_folded_scale_is_bit_identical_to_dividing_first() -> None:
    """With D a power of two, summing and scaling the matmul gives exactly S^k X H_k."""
    from gpg_mujoco.gpg.policy import graph_shift

    g = torch.Generator().manual_seed(4)
    n, fin, fout = 500, 16, 32
    filt = GraphFilter(fin, fout, 3)
    x = torch.randn(n, fin, generator=g)
    index = knn_index(n, 3, g)  # D = 4
    w = filt.linear.weight.detach()
    with torch.no_grad():
        ref = torch.nn.functional.linear(x, w[:, :fin], filt.linear.bias)
        s1 = graph_shift(x, index)
        ref = ref.addmm(s1, w[:, fin:2 * fin].t())
        ref = ref.addmm(graph_shift(s1, index), w[:, 2 * fin:].t())
        assert torch.equal(filt(x, index), ref)


# ------------------------------------------------------------------------------ equivariance


@pytest.mark.parametrize("squash", [False, True])
@pytest.mark.parametrize("kind", ["gnn", "mlp"])
def test_permutation_equivariance(kind: str, squash: bool) -> None:
    """Relabelling robots relabels the actions (Proposition 2)."""
    policy = make(kind, squash=squash)
    g = torch.Generator().manual_seed(3)
    n = 12
    feats = torch.randn(n, OBS, generator=g)
    neigh = knn_index(n, 4, g)
    perm = torch.randperm(n, generator=g)
    inv = torch.empty_like(perm)
    inv[perm] = torch.arange(n)
    out = policy(feats, neigh)
    out_p = policy(feats[perm], inv[neigh[perm]])
    torch.testing.assert_close(out_p, out[perm], atol=1e-5, rtol=0)

    # batched, every episode permuted differently
    b = 3
    feats = torch.randn(b, n, OBS, generator=g)
    neigh = torch.stack([knn_index(n, 3, g) for _ in range(b)])
    out = policy(feats, neigh)
    fp, np_, expected = [], [], []
    for e in range(b):
        perm = torch.randperm(n, generator=g)
        inv = torch.empty_like(perm)
        inv[perm] = torch.arange(n)
        fp.append(feats[e][perm])
        np_.append(inv[neigh[e][perm]])
        expected.append(out[e][perm])
    out_p = policy(torch.stack(fp), torch.stack(np_))
    torch.testing.assert_close(out_p, torch.stack(expected), atol=1e-5, rtol=0)


def test_squashed_mean_stays_in_the_unit_ball_and_keeps_direction() -> None:
    from gpg_mujoco.gpg.policy import radial_tanh

    x = torch.tensor([[0.0, 0.0], [1e-6, 0.0], [0.3, -0.4], [30.0, 40.0]], dtype=torch.float64)
    y = radial_tanh(x)
    r = x.norm(dim=-1)
    torch.testing.assert_close(y.norm(dim=-1), torch.tanh(r), atol=1e-12, rtol=0)
    assert torch.isfinite(y).all() and (y.norm(dim=-1) <= 1).all()
    torch.testing.assert_close(y[2] / y[2].norm(), x[2] / r[2])  # direction kept
    x.requires_grad_(True)
    radial_tanh(x).sum().backward()
    assert torch.isfinite(x.grad).all()  # no NaN gradient at the origin
    policy = make("gnn", squash=True)
    with torch.no_grad():
        policy.layers[-1].linear.bias.fill_(50.0)  # a mean far outside the unit ball
    g = torch.Generator().manual_seed(1)
    out = policy(torch.randn(7, OBS, generator=g), knn_index(7, 2, g))
    assert (out.norm(dim=-1) < 1 + 1e-6).all()


# ------------------------------------------------------------------------------ locality


@pytest.mark.parametrize("hidden,taps", [((8,), 2), ((8, 8), 3), ((8, 8), 1)])
def test_locality_receptive_field(hidden: tuple[int, ...], taps: int) -> None:
    """A robot's action depends only on robots within L*(K-1) hops; the boundary one counts."""
    torch.manual_seed(4)
    policy = GraphPolicy(OBS, ACT, hidden=hidden, taps=taps).double()
    hops = (len(hidden) + 1) * (taps - 1)
    assert policy.receptive_hops == hops
    n = 16
    far = n - 1
    neigh = chain_index(n)
    g = torch.Generator().manual_seed(5)
    feats = torch.randn(n, OBS, generator=g, dtype=torch.float64)
    pert = feats.clone()
    pert[far] += 3.0
    delta = (policy(pert, neigh) - policy(feats, neigh)).abs().amax(dim=1)
    dist = far - torch.arange(n)
    assert delta[dist > hops].max() < 1e-12
    assert delta[dist == hops].item() > 1e-9  # exactly at the boundary: must change


# ------------------------------------------------------------------------------ shapes


@pytest.mark.parametrize("kind", ["gnn", "mlp"])
@pytest.mark.parametrize("n,deg", [(1, 0), (3, 2), (1000, 4)])
def test_output_shapes(kind: str, n: int, deg: int) -> None:
    policy = make(kind)
    assert isinstance(policy, GraphPolicy if kind == "gnn" else MLPPolicy)
    g = torch.Generator().manual_seed(6)
    feats = torch.randn(n, OBS, generator=g)
    neigh = knn_index(n, deg, g)
    assert neigh.shape == (n, deg + 1)
    assert policy(feats, neigh).shape == (n, ACT)
    assert policy(feats[None].expand(2, n, OBS), neigh[None].expand(2, n, deg + 1)).shape == (
        2, n, ACT)
    actions = policy.act(feats, neigh)
    assert actions.shape == (n, ACT)
    assert policy.log_prob(feats, neigh, actions).shape == ()
    assert policy.log_prob(feats[None], neigh[None], actions[None]).shape == (1,)
    assert policy.distribution(feats, neigh).mean.shape == (n, ACT)


def test_bad_inputs_raise() -> None:
    policy = make("gnn")
    feats = torch.randn(2, 4, OBS)
    neigh = torch.zeros(2, 4, 3, dtype=torch.long)
    with pytest.raises(ValueError, match="obs_dim"):
        policy(torch.randn(2, 4, OBS + 1), neigh)
    with pytest.raises(ValueError, match=r"\[0, 4\)"):
        policy(feats, neigh + 4)  # would silently read the next episode
    with pytest.raises(ValueError, match="neighbours"):
        policy(feats, neigh[:, :3])
    with pytest.raises(ValueError, match="neighbours"):
        policy(feats, None)
    make("mlp")(feats, None)  # the baseline needs no graph


# ------------------------------------------------------------------------------ probabilities


@pytest.mark.parametrize("kind", ["gnn", "mlp"])
def test_log_prob_is_sum_of_per_robot_log_probs_and_grads_flow(kind: str) -> None:
    policy = make(kind)
    g = torch.Generator().manual_seed(7)
    b, n = 2, 5
    feats = torch.randn(b, n, OBS, generator=g)
    neigh = torch.stack([knn_index(n, 2, g) for _ in range(b)])
    actions = policy.act(feats, neigh, generator=g)
    lp = policy.log_prob(feats, neigh, actions)
    mean = policy(feats, neigh).detach()
    std = policy.log_std.detach().exp()
    for e in range(b):
        total = 0.0
        for i in range(n):
            for j in range(ACT):
                z = (actions[e, i, j] - mean[e, i, j]) / std[j]
                total += -0.5 * z.item() ** 2 - math.log(std[j].item()) - 0.5 * math.log(
                    2 * math.pi)
        assert lp[e].item() == pytest.approx(total, abs=1e-4)
    dist_lp = policy.distribution(feats, neigh).log_prob(actions).sum(dim=(1, 2))
    torch.testing.assert_close(lp, dist_lp)
    expected_entropy = policy.distribution(feats, neigh).entropy()[0, 0].sum()
    torch.testing.assert_close(policy.entropy(), expected_entropy)
    torch.testing.assert_close(policy.entropy(n), expected_entropy * n)

    (lp.sum() + policy.entropy()).backward()
    for name, p in policy.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name


def test_training_pass_after_an_inference_pass_of_the_same_shape() -> None:
    """Evaluation (inference mode) and training share shapes, so whatever a forward pass
    caches per shape must still be usable by autograd afterwards."""
    policy = make("gnn")
    g = torch.Generator().manual_seed(9)
    feats = torch.randn(3, 6, OBS, generator=g)
    neigh = torch.stack([knn_index(6, 3, g) for _ in range(3)])
    with torch.inference_mode():
        before = policy(feats, neigh)
    policy.log_prob(feats, neigh, before.clone()).sum().backward()
    assert all(p.grad is not None for p in policy.parameters())


@pytest.mark.parametrize("kind", ["gnn", "mlp"])
def test_batched_equals_per_episode(kind: str) -> None:
    policy = make(kind)
    g = torch.Generator().manual_seed(8)
    b, n = 3, 7
    feats = torch.randn(b, n, OBS, generator=g)
    neigh = torch.stack([knn_index(n, 3, g) for _ in range(b)])
    out = policy(feats, neigh)
    lp = policy.log_prob(feats, neigh, out + 0.1)
    for e in range(b):
        torch.testing.assert_close(out[e], policy(feats[e], neigh[e]), atol=1e-6, rtol=0)
        torch.testing.assert_close(
            lp[e], policy.log_prob(feats[e], neigh[e], out[e] + 0.1), atol=1e-5, rtol=0)


def test_seed_determinism() -> None:
    a, b, c = make("gnn", seed=11), make("gnn", seed=11), make("gnn", seed=12)
    for (ka, va), (_, vb) in zip(a.state_dict().items(), b.state_dict().items(), strict=True):
        assert torch.equal(va, vb), ka
    assert not torch.equal(a.layers[0].linear.weight, c.layers[0].linear.weight)
    feats, neigh = torch.randn(4, OBS), knn_index(4, 2, torch.Generator().manual_seed(0))
    act_a = a.act(feats, neigh, generator=torch.Generator().manual_seed(5))
    act_b = b.act(feats, neigh, generator=torch.Generator().manual_seed(5))
    act_c = a.act(feats, neigh, generator=torch.Generator().manual_seed(6))
    assert torch.equal(act_a, act_b) and not torch.equal(act_a, act_c)
    torch.testing.assert_close(a.act(feats, neigh, deterministic=True), a(feats, neigh))


# ------------------------------------------------------------------------------ checkpoints

LAYOUT = {"sense_robots": 2, "sense_goals": 3, "fields": ("vel", "robots", "goals")}


@pytest.mark.parametrize("kind", ["gnn", "mlp"])
def test_save_load_round_trip(tmp_path, kind: str) -> None:
    import numpy as np

    policy = make(kind, activation="relu", log_std_init=-1.0, squash=True)
    cfg = PolicyConfig(kind=kind, hidden=(16, 16), taps=3, activation="relu", log_std_init=-1.0,
                       squash=True)
    with torch.no_grad():
        policy.log_std.add_(0.3)
    path = tmp_path / "sub" / "policy.pt"
    meta = {"observation_layout": LAYOUT, "step": np.int64(7), "ret": np.float32(1.5)}
    save_policy(path, policy, cfg, meta)
    assert [p.name for p in path.parent.iterdir()] == ["policy.pt"]  # no temp file left
    loaded, ckpt = load_policy(path, expected_obs_dim=OBS, expected_layout=dict(LAYOUT))
    assert isinstance(loaded, type(policy))
    assert ckpt["metadata"]["step"] == 7 and ckpt["obs_dim"] == OBS
    assert PolicyConfig.from_dict(ckpt["policy_config"]) == cfg
    g = torch.Generator().manual_seed(9)
    feats, neigh = torch.randn(2, 6, OBS, generator=g), torch.stack(
        [knn_index(6, 2, g) for _ in range(2)])
    assert torch.equal(policy(feats, neigh), loaded(feats, neigh))
    assert torch.equal(policy.log_std, loaded.log_std)


def test_load_errors(tmp_path) -> None:
    policy = make("gnn")
    cfg = PolicyConfig(kind="gnn", hidden=(16, 16), taps=3)
    path = tmp_path / "policy.pt"
    save_policy(path, policy, cfg, {"observation_layout": LAYOUT})

    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(ValueError, match="is not a gpg-mujoco checkpoint / is corrupt"):
        load_policy(truncated)
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a checkpoint at all")
    with pytest.raises(ValueError, match="corrupt"):
        load_policy(garbage)
    missing = tmp_path / "missing.pt"
    torch.save({"state_dict": policy.state_dict()}, missing)
    with pytest.raises(ValueError, match="missing key"):
        load_policy(missing)
    with pytest.raises(FileNotFoundError):
        load_policy(tmp_path / "nope.pt")

    with pytest.raises(ValueError, match=rf"obs_dim={OBS}.*obs_dim={OBS + 3}"):
        load_policy(path, expected_obs_dim=OBS + 3)
    with pytest.raises(ValueError, match="sense_robots: checkpoint 2 vs expected 4"):
        load_policy(path, expected_layout={**LAYOUT, "sense_robots": 4})
    with pytest.raises(ValueError, match="sense_obstacles"):
        load_policy(path, expected_layout={**LAYOUT, "sense_obstacles": 1})
    with pytest.raises(ValueError, match="kind"):
        save_policy(tmp_path / "x.pt", policy, PolicyConfig(kind="mlp"), {})


@pytest.mark.parametrize("kind", ["gnn", "mlp"])
def test_widen_inputs_keeps_the_actions_whatever_the_new_features_hold(kind):
    torch.manual_seed(0)
    config = PolicyConfig(kind=kind, hidden=(16, 8), taps=3)
    policy = build_policy(config, obs_dim=5, action_dim=2)
    wide = widen_inputs(policy, config, extra=3)
    assert wide.obs_dim == 8
    x = torch.randn(2, 6, 5)
    nbrs = torch.randint(0, 6, (2, 6, 3))
    extra = torch.randn(2, 6, 3) * 10.0
    with torch.no_grad():
        want = policy(x, nbrs)[0]
        got = wide(torch.cat([x, extra], dim=2), nbrs)[0]
    torch.testing.assert_close(got, want, rtol=1e-6, atol=1e-6)
    # The new weights are trainable: a gradient reaches them.
    out = wide(torch.cat([x, extra], dim=2), nbrs)[0].sum()
    out.backward()
    first = wide.layers[0].linear.weight if kind == "gnn" else wide.net[0].weight
    assert first.grad.view(first.shape[0], -1, 8)[..., 5:].abs().sum() > 0
    with pytest.raises(ValueError, match="extra must be an integer >= 1"):
        widen_inputs(policy, config, extra=0)
    with pytest.raises(ValueError, match="config.kind"):
        widen_inputs(policy, PolicyConfig(kind="mlp" if kind == "gnn" else "gnn"), extra=1)
