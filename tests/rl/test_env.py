"""The RL env: reward terms, observation/action shapes, a scripted rim grasp, PPO and checkpoints."""

from __future__ import annotations

import math
from types import SimpleNamespace

import pytest
import torch

from dualwarp.data.store import InteractionStore
from dualwarp.rl.collect import RLRoundSource, RLSamplerConfig
from dualwarp.rl.env import (
    ACTION_DIM,
    OBS_DIM,
    DualGripperEnv,
    RewardConfig,
    observation_dim,
    rim_finger_axes,
    trial_reward,
    yaw_frame,
)
from dualwarp.rl.policy import (
    DOWNWARD_GRASPS,
    load_policy,
    make_runner,
    policy_actions,
    save_policy,
    train_policy,
)
from dualwarp.rl.prior import GeometricPrior
from dualwarp.rotation import rotation_to_6d
from dualwarp.tasks import get_task
from dualwarp.trials.collect import collect

DOWN = torch.tensor([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]])  # approach -z, finger +x
UP = torch.tensor([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])  # approach +z, finger +x


def _outcome(rise, tilt, success, valid, closed, lifted):
    B = len(rise)
    disp = torch.zeros(B, 3)
    disp[:, 2] = torch.tensor(rise)
    return SimpleNamespace(
        displacement=disp,
        tilt=torch.tensor(tilt),
        success=torch.tensor(success),
        valid=torch.tensor(valid),
        grasp_closed=torch.tensor(closed),
        grasp_lifted=torch.tensor(lifted),
    )


def test_reward_terms():
    cfg = get_task("picking-up").protocol(steady_tilt=math.radians(3.0))
    out = _outcome(
        rise=[0.10, 0.02, 0.10, 0.02, 0.10, -0.01],
        tilt=[0.01, 0.01, 0.5, 0.5, 0.01, 0.0],
        success=[True, False, False, False, True, False],
        valid=[True, True, True, True, False, True],
        closed=[[True, True], [True, True], [True, False], [False, False], [True, True], [True, True]],
        lifted=[[True, True], [True, False], [False, False], [False, False], [True, True], [True, True]],
    )
    r = trial_reward(out, cfg)
    expected = torch.tensor([1.0 + 1.0, 20 * 0.02 + 0.5, 0.15, 0.0, 0.0, 1.0])
    torch.testing.assert_close(r, expected)
    r2 = trial_reward(out, cfg, config=RewardConfig(grasp_closed=0.0, grasp_lifted=0.0))
    torch.testing.assert_close(r2, torch.tensor([1.0, 0.4, 0.15, 0.0, 0.0, 0.0]))
    # Other tasks earn the success term only.
    push = trial_reward(out, get_task("pushing").protocol())
    torch.testing.assert_close(push, torch.tensor([1.0, 0.0, 0.0, 0.0, 0.0, 0.0]))


def test_rim_finger_axes_lie_across_rims_and_walls():
    g = torch.Generator().manual_seed(0)
    # A ring rim of radius 0.15 m and 8 mm width, and a straight wall top along y; 2,000 points each.
    angle = torch.rand(2000, generator=g) * 2 * math.pi
    radius = 0.15 + (torch.rand(2000, generator=g) - 0.5) * 0.008
    ring = torch.stack([radius * angle.cos(), radius * angle.sin(), torch.full_like(angle, 0.3)], -1)
    wall = torch.stack([
        (torch.rand(2000, generator=g) - 0.5) * 0.008 + 0.05,
        (torch.rand(2000, generator=g) - 0.5) * 0.4,
        torch.full((2000,), 0.2),
    ], -1)
    flat = torch.cat([(torch.rand(2000, 2, generator=g) - 0.5) * 0.4, torch.full((2000, 1), 0.1)], -1)
    points = torch.stack([ring, ring, wall, flat])
    valid = torch.ones(4, 2000, dtype=torch.bool)
    valid[1, :] = False  # nothing seen near the contact: world x
    at = math.radians(60.0)
    contact = torch.tensor([[0.15 * math.cos(at), 0.15 * math.sin(at), 0.3], [0.15, 0.0, 0.3],
                            [0.05, 0.03, 0.2], [0.0, 0.0, 0.1]])
    axes = rim_finger_axes(points, valid, contact)
    torch.testing.assert_close(axes.norm(dim=1), torch.ones(4))
    assert axes[:, 2].abs().max() == 0.0
    radial = torch.tensor([math.cos(at), math.sin(at)])
    assert abs(float(axes[0, :2] @ radial)) > math.cos(math.radians(10.0))  # across the ring: radial
    torch.testing.assert_close(axes[1], torch.tensor([1.0, 0.0, 0.0]))
    assert abs(float(axes[2, 0])) > math.cos(math.radians(10.0))  # across the wall along y: x
    torch.testing.assert_close(axes[3], torch.tensor([1.0, 0.0, 0.0]))  # a flat top: no rim
    R = yaw_frame(axes)
    torch.testing.assert_close(R @ R.transpose(1, 2), torch.eye(3).expand(4, 3, 3), atol=1e-6, rtol=0)
    torch.testing.assert_close(R[:, :, 0], axes)


@pytest.fixture(scope="module")
def env(source):
    return DualGripperEnv(source, GeometricPrior(), seed=3)


def test_observations_and_scripted_rim_grasp(env, rims):
    obs = env.get_observations()["policy"]
    assert obs.shape == (2, OBS_DIM) and env.num_actions == ACTION_DIM
    assert observation_dim(env.source.task) == OBS_DIM == 13
    assert observation_dim("pushing") == 16 and observation_dim("rotating") == 14
    e = env.episode
    torch.testing.assert_close(obs[:, :7], e["observation"].pose)
    torch.testing.assert_close(obs[:, 7:10], e["p1"])
    torch.testing.assert_close(obs[:, 10:13], e["p2"])
    # The prior's contacts are scan points of the episode.
    rows = torch.arange(2)
    torch.testing.assert_close(e["p1"], e["observation"].cloud.points_world[rows, e["index1"]])
    # Env 0: both rims gripped from above (a known good pick-up); env 1: the same points, approach
    # pointing away from the bucket (nothing to close on).
    p1, p2 = rims
    env.set_contacts(torch.stack([p1, p1]), torch.stack([p2, p2]), task_world=torch.tensor([[0.0, 0, 1]] * 2))
    down, up = rotation_to_6d(DOWN), rotation_to_6d(UP)
    actions = torch.stack([torch.cat([down, down]), torch.cat([up, up])])
    before = env.rounds
    next_obs, reward, dones, extras = env.step(actions)
    out = env.last["outcome"]
    assert out.valid[0] and out.success[0] and out.grasp_closed[0].all() and out.grasp_lifted[0].all()
    assert reward[0].item() == pytest.approx(
        2.0
    )  # success 1 + grasp held after closing 0.5 + after lifting 0.5
    assert reward[1].item() == pytest.approx(0.0)
    assert next_obs["policy"].shape == (2, OBS_DIM) and env.rounds == before + 1
    assert dones.shape == (2,) and bool((dones == 1).all())
    assert set(extras["log"]) >= {"/trial/reward", "/trial/success"}
    with pytest.raises(ValueError, match="actions must have shape"):
        env.step(torch.zeros(2, 6))


def test_two_ppo_iterations_and_policy_round_trip(env, tmp_path):
    runner = make_runner(env, log_dir=tmp_path / "ppo")
    # The untrained actor's mean action: both grippers grasping top-down.
    start = policy_actions(runner, env.get_observations())
    torch.testing.assert_close(start, torch.tensor([DOWNWARD_GRASPS] * 2), atol=0.05, rtol=0.0)
    runner = train_policy(env, 2, runner=runner)
    assert runner.current_learning_iteration == 1
    assert sorted(p.name for p in (tmp_path / "ppo").glob("model_*.pt")) == ["model_0.pt", "model_1.pt"]
    path = save_policy(tmp_path / "policy.pt", runner)
    loaded = load_policy(path, env)
    obs = env.get_observations()
    a, b = policy_actions(runner, obs), policy_actions(loaded, obs)
    assert a.shape == (2, ACTION_DIM)
    torch.testing.assert_close(a, b)
    for k, v in runner.alg.actor.state_dict().items():
        torch.testing.assert_close(v, loaded.alg.actor.state_dict()[k])
    world = DualGripperEnv(env.source, env.prior, seed=3, contact_frame="world")
    with pytest.raises(ValueError, match="'rim' contact frame"):
        load_policy(path, world)
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="junk.pt"):
        load_policy(tmp_path / "junk.pt", env)
    # The policy collects one round into the ordinary dataset format, collaboration check included.
    rl = RLRoundSource(
        env.source, env.prior, loaded, config=RLSamplerConfig(prior="geometric"), policy_id="test"
    )
    summary = collect(rl, tmp_path / "data", positives=1000, max_rounds=1, progress=False)
    assert summary.rounds == 1 and summary.trials_run == 2
    store = InteractionStore(tmp_path / "data")
    assert store.config["source"] == "rl" and store.config["rl"]["policy"] == "test"
    assert store.trial_count == 2


def test_ppo_cut_off_resumes_and_the_record_keeps_every_time(source, tmp_path, monkeypatch):
    import json

    import dualwarp.rl.collect as rc

    monkeypatch.setattr(rc, "run_single_gripper_trials", lambda base, rounds, seed: SimpleNamespace(count=2))
    monkeypatch.setattr(rc, "train_prior", lambda prior, data, config: {"critic_loss": 0.5})
    monkeypatch.setattr(rc, "PPO_SEGMENT", 1)
    real_train_policy = rc.train_policy
    segments = []

    def cut_off_in_the_second_segment(*args, **kwargs):
        segments.append(1)
        if len(segments) == 2:
            raise KeyboardInterrupt("killed during PPO")
        return real_train_policy(*args, **kwargs)

    monkeypatch.setattr(rc, "train_policy", cut_off_in_the_second_segment)
    cfg = RLSamplerConfig(ppo_iterations=2)
    with pytest.raises(KeyboardInterrupt):
        rc.prepare_sampler(source, tmp_path, config=cfg, log=lambda line: None)
    first = json.loads((tmp_path / "sampler.json").read_text())
    assert first["prior_seconds"] > 0 and "ppo_seconds" not in first
    assert (tmp_path / rc.PARTIAL_POLICY).exists() and not (tmp_path / "policy.pt").exists()
    lines = []
    rc.prepare_sampler(source, tmp_path, config=cfg, log=lines.append)
    assert any("resuming" in line and "after 1 of 2" in line for line in lines)
    assert len(segments) == 3  # one segment before the cut, the cut one, one after resuming
    second = json.loads((tmp_path / "sampler.json").read_text())
    assert second["prior_seconds"] == first["prior_seconds"] and second["ppo_seconds"] > 0
    assert (tmp_path / "policy.pt").exists() and not (tmp_path / rc.PARTIAL_POLICY).exists()


def test_rl_rounds_with_solo_replays_of_pair_successes_give_the_same_verdicts(source, rims, monkeypatch):
    """A two-pass RL round (pairs alone, then the successful pair replayed with both solos) labels
    its trials exactly as the one-pass round: env 0 grips both rims (pair succeeds, no solo does),
    env 1 points both grippers away from the rims (an invalid trial, so no solo replay runs)."""
    from dataclasses import replace

    import dualwarp.rl.collect as rc
    from dualwarp.trials.collect import EngineRoundSource

    down, up = rotation_to_6d(DOWN), rotation_to_6d(UP)
    scripted = torch.stack([torch.cat([down, down]), torch.cat([up, up])])
    monkeypatch.setattr(rc, "policy_actions", lambda runner, obs, stochastic: scripted)
    p1, p2 = rims

    def rounds_of(base):
        rl = RLRoundSource(
            base, GeometricPrior(), SimpleNamespace(), config=RLSamplerConfig(prior="geometric")
        )
        draw = rl.env.new_episodes

        def rim_episodes(generator=None):
            e = draw(generator)
            rl.env.set_contacts(torch.stack([p1, p1]), torch.stack([p2, p2]),
                                task_world=torch.tensor([[0.0, 0, 1]] * 2))
            return e

        rl.env.new_episodes = rim_episodes
        return rl.run_round(0, 11).trials

    two_pass_config = replace(source.cfg, solo_replays="pair_successes", solo_check_trials=1)
    catalog = SimpleNamespace(assets=lambda task, split: source.entries)
    two_pass = EngineRoundSource("picking-up", config=two_pass_config, catalog=catalog, device="cpu")
    a, b = rounds_of(source), rounds_of(two_pass)
    assert a["valid"][0] and a["success"][0] and a["positive"].tolist() == [True, False]
    for name in ("success", "valid", "positive"):
        assert torch.equal(a[name], b[name]), name
    replayed = a["valid"] & a["success"]
    for name in ("solo1", "solo2"):
        assert torch.equal(a[name][replayed], b[name][replayed]), name
        assert not b[name][~replayed].any(), name
