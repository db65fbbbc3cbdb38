"""Write the curriculum specs of the shipped policies (train/<setting>_<N>.toml).

Recipe (same for every setting): DAgger towards the collision-aware re-planned Hungarian expert
(`safe_hungarian`: squared-distance assignment re-solved every step, own top speed, tau=0.15 s
slow-down, closing velocity removed within 0.2 m of contact, sliding around obstacles), then
GPG policy-gradient fine-tuning on the task with the shaped reward and a collision penalty.
Sensing is local, as the suite's problem is: a robot senses at most its 3 nearest goals and
3 nearest other robots and talks to its 3 nearest (obstacles as in the task). With 3 robots
that is every goal and robot (sense_goals = 3, sense_robots = degree = 2); with 5 and 10 the
3 goals are the nearest ones no other robot occupies (`sense_free_goals`, LOCAL).

    python train/make_specs.py && gpg-mujoco train train/single_integrator_5.toml
"""

from pathlib import Path

SETTINGS = ("single_integrator", "point_mass", "obstacles")
# Settings that missed the strict-success target with the default knobs (first round):
# a wider safety margin in the expert, longer DAgger, a stronger GPG fine-tune.
RETUNED = {
    # With local sensing the expert's push (see obstacles_10 below) lifts strict success on
    # the validation split (200 episodes, coverage / strict) from 0.99/0.80 to 0.99/0.92.
    ("obstacles", 5): {"dagger": 150, "margin": 0.3, "pg": 40, "pg_lr": 1e-4,
                       "push": ", robot_push = 0.5"},
    # The 64-wide network underfits the 10-robot assignment (imitation loss 0.07-0.08 after
    # 100 iterations); 256 wide reaches 0.02-0.03 and lifts strict success 0.64 -> 0.72.
    # FAST (below) then brings it to 128 wide.
    ("single_integrator", 10): {"dagger": 150, "epochs": 3, "hidden": "[256, 256]"},
    # With near-contact weighting (NEAR), 128 wide and 150 DAgger iterations x 3 epochs lift
    # the point mass's stage evaluation 0.94/0.69 -> 0.98/0.71 (coverage / strict); 40 GPG
    # iterations instead of 20 gave 0.98/0.69, 200 DAgger iterations x 2 epochs 0.98/0.70
    # (0.98/0.76 before its GPG stage). 128 wide did not help obstacles (0.94/0.57).
    # The expert's push (see obstacles_10 below) lifts the point mass from 0.98/0.68 to
    # 0.98/0.92 on the same 300 episodes; 256 wide without it gave 0.98/0.69 (DAgger alone).
    ("point_mass", 10): {"dagger": 150, "epochs": 3, "hidden": "[128, 128]",
                         "push": ", robot_push = 0.5"},
    # The expert also pushes robots inside its 0.2 m margin apart (robot_push = 0.5 m/s at
    # contact; it still covers every goal with no collision in 100 of 100 episodes). Its
    # removal-only rule left contact marginally stable: the student's small bias towards a
    # neighbour drifted into it. 300 episodes (seed 5000), coverage / strict: 0.97/0.62 ->
    # 0.99/0.73 (0.2 m margin). Not helped (same 300 episodes): 128 or 256 wide (DAgger
    # alone 0.95/0.60; stage evaluation 0.97/0.66), DAgger towards the observable local_greedy
    # expert with 200-step episodes (1.00/0.61), 30 more DAgger iterations at lr 1e-4
    # (0.98/0.66), and pushing robots off obstacles as well (obstacle_push = 0.5: 0.97/0.67).
    # A 0.3 m margin with the push gives 0.94/0.77; push 1.0 at 0.2 m 0.94/0.70. With both,
    # 128 wide and 150 DAgger iterations x 3 epochs (as the point mass) give 0.95/0.78 and a
    # stage evaluation of 0.97/0.85 (shipped). On the 64-wide network, tried from the same
    # spec: the expert's obstacle margin (default 0.3 m) at 0.2 m 0.97/0.79 (stage evaluation
    # 0.93/0.75), at 0.15 m 0.96/0.73, at 0.4 m 0.95/0.74; robot push 0.7 0.91/0.76; obstacle
    # push 0.2 0.96/0.77; and a 150-iteration strict GPG stage (log_std -2.5, collision
    # penalty 20) after the first 0.91/0.74.
    ("obstacles", 10): {"dagger": 150, "epochs": 3, "hidden": "[128, 128]", "margin": 0.3,
                        "push": ", robot_push = 0.5"},
}
# Training in minutes: the 10-robot DAgger fits cost ~95 % of their training (bench_training.py):
# 3 epochs over an 8-iteration buffer, so every iteration after the 8th fitted 24 iterations' data.
# Their graphs are complete (degree N - 1 plus the robot itself), where S^2 = S: a third tap adds
# compute and nothing a second cannot express. Tried on single_integrator_10 (validation split,
# 200 episodes, coverage / strict; CPU seconds of the whole training, one thread): 256 wide,
# 3 taps, buffer 8 x 3 epochs (shipped until then) 0.985/0.845 (5283 s of wall time when
# trained); 128 wide, 3 taps, buffer 4 x 1 epoch 0.96/0.705 (426 s); 256 wide, 2 taps, buffer
# 4 x 1 0.995/0.79 (529 s); 128 wide, 2 taps, buffer 8 x 1 epoch 1.00/0.84 (435 s). That one
# (FAST) for all three: point mass 0.985/0.895 (was 0.96/0.875; 536 s), obstacles 0.955/0.77
# (was 0.955/0.775; 569 s), on the same validation episodes. With local sensing (LOCAL) the
# graph is no longer complete; 2 taps are then one hop a layer, 3 hops over the 3 layers.
FAST = {"hidden": "[128, 128]", "taps": 2, "epochs": 1}
# A second, longer GPG stage after the first (obstacles_5 only). The 10-robot settings, with
# free goals, stop after the first: a second one lowered every 10-robot student (stage
# evaluations, coverage / strict: single integrator 1.00/0.70 -> 0.93/0.61, point mass
# 0.99/0.57 -> 0.96/0.54, obstacles 1.00/0.44 -> 0.94/0.41).
EXTRA_GPG = {("obstacles", 5): 40}
# Strict stage: a low-noise GPG fine-tune with a 4x collision penalty (obstacles_5 missed the
# strict target by 3 points; the same stage made the 10-robot settings worse, so it is not
# applied to them).
STRICT = {("obstacles", 5): 150}
# Goals another robot occupies are hidden from the rest (sense_free_goals). With 10 robots and
# full sensing the student leaves a goal uncovered in 11-31 % of episodes (two robots settle
# on one goal); hiding occupied goals (and stopping after the first GPG stage) lifts coverage
# success 0.89 -> 0.99 (single integrator), 0.82 -> 0.96 (point mass) and 0.69 -> 0.99
# (obstacles); strict success 0.72 -> 0.72, 0.56 -> 0.53 and 0.40 -> 0.39 (seed 2026).
TEN_ROBOTS = {(setting, 10) for setting in SETTINGS}
# Local sensing (the 3 nearest free goals, the 3 nearest robots, degree 3) replaced the full
# sensing above (every goal and robot, complete graph; now the upper-bound row of
# docs/results/local_sensing.md). Same recipes otherwise; validation split, 200 episodes,
# coverage / strict, local (full where measured on the same episodes): 5 robots single
# integrator 1.00/0.90, point mass 1.00/0.89, obstacles 0.99/0.80; 10 robots 0.99/0.91
# (1.00/0.84), 1.00/0.98 (0.985/0.895), 0.97/0.79 (0.955/0.77). Test split:
# docs/results/local_sensing.md (obstacles_5 missed its strict target, 0.80 for 0.85, until it
# took the expert's push: RETUNED).
LOCAL = 3
# DAgger loss weighted towards near-contact states: robot-steps within 0.2 m (surface gap) of
# another robot or an obstacle weigh 10x (imitation.near_weight / near_gap). Those states, where
# the expert's safety term acts, are rare in the data and are where the 10-robot students
# collided. Stage evaluations after the first GPG stage, coverage / strict, plain -> weighted:
# point mass 0.99/0.57 -> 0.94/0.69, obstacles 1.00/0.44 -> 0.99/0.64. Weight 30 was worse
# for the point mass (0.88/0.65), and a 0.3 m gap worse for obstacles (0.99/0.57).
# At 5 robots, once contacts between control steps counted, the plain students missed the
# strict target; weighted (validation split, 200 episodes, strict plain -> weighted): single
# integrator 0.78 -> 0.92, point mass 0.69 -> 0.92, obstacles 0.81 -> 0.89.
NEAR = TEN_ROBOTS | {(setting, 5) for setting in SETTINGS}
# GPG stages that keep a behaviour-cloning anchor in their loss (TrainConfig.bc, DAPG-style):
# the policy's own sampled episodes, labelled by the DAgger expert, with the anchor's squared
# error (near-contact weighted as in NEAR) added at `coef` x. Tried on the 10-robot students
# (40 GPG iterations, lr 1e-4, from the same DAgger student; at coef 100 the anchor's gradient
# is ~7x the policy gradient's). Stage evaluations (100 episodes), coverage / strict, obstacles:
# DAgger alone 0.95/0.64, no anchor 0.94/0.61, coef 10 0.98/0.66, 100 0.99/0.70, 1000
# 0.96/0.67. On 300 other episodes (seed 5000) the gain is gone: obstacles DAgger alone
# 0.97/0.65, shipped 0.97/0.62, coef 100 0.99/0.62; point mass 0.97/0.64, 0.98/0.68 and
# 0.98/0.64. So no shipped spec uses it.
ANCHORED: dict[tuple[str, int], dict[str, float]] = {}
ANCHOR = ("bc = {{ expert = \"safe_hungarian\", expert_kwargs = {{ tau = 0.15, robot_margin = "
          "{margin} }}, coef = {coef}, near_weight = 10.0, near_gap = 0.2 }}\n")
# An appended GPG stage; `extra` holds lines only some stages set.
GPG_STAGE = """
[[stages]]
name = "{name}"
batch_episodes = 64
iterations = {iterations}
lr = 1e-4
log_std = {log_std}
{extra}eval_episodes = {eval_episodes}
"""
TEMPLATE = """# Generated by train/make_specs.py: DAgger warm start, then GPG fine-tuning (last).
[defaults]
task = "disks/{setting}_{n}"
task_overrides = {{ {sensing} }}
batch_episodes = 32
world = {{ episode_steps = 100, reward = "shaped", collision_penalty = 5.0 }}
seed = 0
policy = {{ kind = "gnn", hidden = {hidden}, taps = {taps}, log_std_init = -1.0 }}
checkpoint_every = 5

[[stages]]
name = "dagger"
iterations = 0
eval_episodes = 100
imitation = {{ expert = "safe_hungarian", \
expert_kwargs = {{ tau = 0.15, robot_margin = {margin}{push} }}, iterations = {dagger}, \
beta_start = 1.0, beta_end = 0.0, buffer = 8, epochs = {epochs}, lr = 1e-3{near} }}

[[stages]]
name = "gpg"
batch_episodes = 64
iterations = {pg}
lr = {pg_lr}
log_std = -2.0
eval_episodes = 100
{bc}"""


def main() -> None:
    here = Path(__file__).resolve().parent
    for setting in SETTINGS:
        for n in (3, 5, 10):
            knobs = {"dagger": {3: 80, 5: 100, 10: 100}[n], "pg": {3: 30, 5: 30, 10: 20}[n],
                     "margin": 0.2, "pg_lr": 3e-5, "epochs": 2, "hidden": "[64, 64]",
                     "push": "", "taps": 3}
            knobs.update(RETUNED.get((setting, n), {}))
            if (setting, n) in TEN_ROBOTS:
                knobs.update(FAST)
            sensing = (f"sense_goals = {n}, sense_robots = {n - 1}, degree = {n - 1}"
                       if n <= LOCAL + 1 else
                       f"sense_goals = {LOCAL}, sense_robots = {LOCAL}, degree = {LOCAL}, "
                       f"sense_free_goals = true")
            near = ", near_weight = 10.0, near_gap = 0.2" if (setting, n) in NEAR else ""
            anchored = ANCHORED.get((setting, n))
            bc = "" if anchored is None else ANCHOR.format(margin=knobs["margin"], **anchored)
            text = TEMPLATE.format(setting=setting, n=n, sensing=sensing, near=near, bc=bc,
                                   **knobs)
            if (setting, n) in EXTRA_GPG:
                text += GPG_STAGE.format(name="gpg2", iterations=EXTRA_GPG[setting, n],
                                         log_std=-2.0, extra="", eval_episodes=100)
            if (setting, n) in STRICT:
                text += GPG_STAGE.format(name="strict", iterations=STRICT[setting, n],
                                         log_std=-2.5,
                                         extra="world = { collision_penalty = 20.0 }\n",
                                         eval_episodes=0)
            (here / f"{setting}_{n}.toml").write_text(text.replace("\\\n", ""))


if __name__ == "__main__":
    main()
