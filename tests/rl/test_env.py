"""The RL env: reward terms, observations, scripted rim grasps, PPO, CEM and policy checkpoints."""

from __future__ import annotations

import json
import math
from types import SimpleNamespace

import pytest
import torch

from dualwarp.data.store import InteractionStore
from dualwarp.rl.actions import DOWN as DOWN_ROWS
from dualwarp.rl.actions import RESIDUAL_DIM, ActionMapping
from dualwarp.rl.cem import CEMPolicy, train_cem
from dualwarp.rl.collect import RLRoundSource, RLSamplerConfig
from dualwarp.rl.env import (
    OBS_DIM,
    DualGripperEnv,
    RewardConfig,
    observation_dim,
    reward_terms,
    rim_finger_axes,
    trial_reward,
    yaw_frame,
)
from dualwarp.rl.policy import (
    load_policy,
    make_runner,
    policy_actions,
    save_policy,
    train_policy,
)
from dualwarp.rl.prior import GeometricPrior, park_pose
from dualwarp.rotation import rotation_to_6d
from dualwarp.tasks import get_task
from dualwarp.trials.collect import collect

DOWN = torch.tensor(DOWN_ROWS)  # approach -z, finger +x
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


def test_reward_terms_on_scripted_grasps():
    """Exact rewards of scripted outcomes: one gripper holds, both hold and lift, both close and drop,
    a partial lift, invalid, nothing held; the lifted terms are paid above the closed ones."""
    cfg = get_task("picking-up").collection_protocol()  # steady below 3 deg, success above 0.05 m
    assert cfg.steady_tilt == pytest.approx(math.radians(3.0)) and cfg.min_distance == pytest.approx(0.05)
    T, F = True, False
    out = _outcome(
        rise=[0.03, 0.10, 0.0, 0.03, 0.10, 0.0, 0.005],
        tilt=[0.3, 0.01, 0.0, 0.01, 0.01, 0.0, 0.0],
        success=[F, T, F, F, T, F, F],
        valid=[T, T, T, T, F, T, T],
        closed=[[T, F], [T, T], [T, T], [T, T], [T, T], [F, F], [T, T]],
        lifted=[[T, F], [T, T], [F, F], [T, T], [T, T], [F, F], [F, T]],
    )
    terms = reward_terms(out, cfg)
    #                      one holds, lifted rotated | both hold, success | both close, dropped
    #                      | steady partial lift of 3 cm | invalid | valid, nothing held | one drops
    expected = {
        "closed": [0.2, 0.5, 0.5, 0.5, 0.0, 0.0, 0.5],
        "lifted": [0.3, 0.75, 0.0, 0.75, 0.0, 0.0, 0.3],
        "lift": [0.2, 1.0, 0.05, 20 * 0.03, 0.0, 0.05, 0.05],
    }
    for name, values in expected.items():
        torch.testing.assert_close(terms[name], torch.tensor(values), msg=name)
    total = torch.tensor([0.7, 2.25, 0.55, 1.85, 0.0, 0.05, 0.85])
    torch.testing.assert_close(terms["total"], total)
    torch.testing.assert_close(trial_reward(out, cfg), total)
    r = RewardConfig()
    assert r.lifted_one > r.closed_one and r.lifted_both > r.closed_both
    # Other tasks earn the success term only.
    push = trial_reward(out, get_task("pushing").protocol())
    torch.testing.assert_close(push, torch.tensor([0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0]))


def test_the_steadiness_curriculum_narrows_from_10_to_3_degrees():
    cfg = get_task("picking-up").collection_protocol()
    curriculum = RewardConfig(curriculum_start_tilt=math.radians(10.0), curriculum_steps=10)
    tilts = [math.degrees(curriculum.steady_tilt(k, cfg.steady_tilt)) for k in (0, 5, 10, 50)]
    assert tilts == pytest.approx([10.0, 6.5, 3.0, 3.0])
    assert RewardConfig().steady_tilt(0, cfg.steady_tilt) == cfg.steady_tilt
    # A 10 cm lift along l tilted 5 deg: not a success at 3 deg (rotated: 0.2), one at 10 deg.
    out = _outcome(rise=[0.10, 0.10], tilt=[math.radians(5.0)] * 2, success=[False, False],
                   valid=[True, True], closed=[[True, True]] * 2, lifted=[[True, True]] * 2)
    up = torch.tensor([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])  # env 1's lift direction is 90 deg off
    narrow = reward_terms(out, cfg)["lift"]
    first = curriculum.steady_tilt(0, cfg.steady_tilt)
    wide = reward_terms(out, cfg, steady_tilt=first, task_param=up)["lift"]
    torch.testing.assert_close(narrow, torch.tensor([0.2, 0.2]))
    torch.testing.assert_close(wide, torch.tensor([1.0, 0.05]))  # env 1: steady but not along l
    with pytest.raises(ValueError, match="task_param"):
        reward_terms(out, cfg, steady_tilt=math.radians(10.0))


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


def test_observations_and_scripted_rim_grasps(env, rims):
    obs = env.get_observations()["policy"]
    assert obs.shape == (2, OBS_DIM) and env.num_actions == RESIDUAL_DIM
    assert observation_dim(env.source.task) == OBS_DIM == 28
    assert observation_dim("pushing") == 31 and observation_dim("rotating") == 29
    e = env.episode
    ob = e["observation"]
    cloud = ob.cloud
    rows = torch.arange(2)
    # The prior's contacts are scan points of the episode.
    torch.testing.assert_close(e["p1"], cloud.points_world[rows, e["index1"]])
    torch.testing.assert_close(obs[:, :7], ob.pose)
    torch.testing.assert_close(obs[:, 7:13], torch.cat([e["p1"], e["p2"]], 1))
    torch.testing.assert_close(obs[:, 13:16], cloud.normals_world[rows, e["index1"]])
    torch.testing.assert_close(obs[:, 16:19], cloud.normals_world[rows, e["index2"]])
    seen = ob.valid
    torch.testing.assert_close(obs[:, 19:21], rim_finger_axes(cloud.points_world, seen, e["p1"])[:, :2])
    torch.testing.assert_close(obs[:, 21:23], rim_finger_axes(cloud.points_world, seen, e["p2"])[:, :2])
    top = torch.where(seen, cloud.points_world[..., 2], torch.tensor(-1e9)).amax(1)
    torch.testing.assert_close(obs[:, 23], e["p1"][:, 2] - top)
    assert bool((obs[:, 23:25] <= 0).all())
    torch.testing.assert_close(obs[:, 25:28], ob.extents)
    # The zero action is the prior's grasp at the prior's points: top-down, fingers across the rim.
    pair = env.pair_of(torch.zeros(2, RESIDUAL_DIM))
    assert torch.equal(pair.index1, e["index1"]) and torch.equal(pair.p2, e["p2"])
    torch.testing.assert_close(pair.R1, yaw_frame(e["axis1"]) @ DOWN)
    # Any action moves a contact to a scan point at most 2 max_offset away.
    big = env.pair_of(torch.randn(2, RESIDUAL_DIM, generator=torch.Generator().manual_seed(0)) * 50)
    torch.testing.assert_close(big.p1, cloud.points_world[rows, big.index1])
    assert float((big.p1 - e["p1"]).norm(dim=1).max()) <= 2 * env.action_mapping.max_offset + 1e-6
    # Env 0: both rims gripped from above by the zero action (a known good pick-up): both hold, lift
    # and succeed. Env 1: one holds: gripper 1 on the +x rim, gripper 2 closing on nothing 2 m up.
    p1, p2 = (p.float() for p in rims)
    park, _ = park_pose(ob.pose[1:2, :3])
    env.set_contacts(torch.stack([p1, p1]), torch.stack([p2, park[0]]),
                     task_world=torch.tensor([[0.0, 0, 1]] * 2))
    before = env.rounds
    next_obs, reward, dones, extras = env.step(torch.zeros(2, RESIDUAL_DIM))
    out, terms = env.last["outcome"], env.last["terms"]
    torch.testing.assert_close(env.last["pair"].p1, torch.stack([p1, p1]))  # contacts kept exactly
    assert out.valid.all() and out.success[0] and out.grasp_closed[0].all() and out.grasp_lifted[0].all()
    assert out.grasp_closed[1].tolist() == [True, False] and not out.grasp_lifted[1, 1]
    # Env 0: closed by both 0.5 + lifted by both 0.75 + success 1; env 1: closed by one 0.2.
    assert reward[0].item() == pytest.approx(2.25)
    assert terms["closed"][1].item() == pytest.approx(0.2)
    assert terms["lifted"][1].item() in (0.0, pytest.approx(0.3))
    torch.testing.assert_close(reward, terms["closed"] + terms["lifted"] + terms["lift"])
    assert next_obs["policy"].shape == (2, OBS_DIM) and env.rounds == before + 1 and env.steps == 1
    assert dones.shape == (2,) and bool((dones == 1).all())
    assert set(extras["log"]) >= {"/trial/return", "/trial/success", "/trial/reward_closed"}
    assert extras["log"]["/trial/return"].item() == pytest.approx(reward.mean().item())
    with pytest.raises(ValueError, match="actions must have shape"):
        env.step(torch.zeros(2, 12))


def _scalar_tags(log_dir) -> set[str]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    tags = set()
    for events in log_dir.rglob("events.out.tfevents.*"):
        acc = EventAccumulator(str(events))
        acc.Reload()
        tags |= set(acc.Tags()["scalars"])
    return tags


def test_two_ppo_iterations_and_policy_round_trip(env, tmp_path):
    runner = make_runner(env, log_dir=tmp_path / "ppo")
    # The untrained actor's mean action: the zero residual, the prior's grasps.
    start = policy_actions(runner, env.get_observations())
    torch.testing.assert_close(start, torch.zeros(2, RESIDUAL_DIM), atol=0.05, rtol=0.0)
    runner = train_policy(env, 2, runner=runner)
    assert runner.current_learning_iteration == 1
    assert sorted(p.name for p in (tmp_path / "ppo").glob("model_*.pt")) == ["model_0.pt", "model_1.pt"]
    # rsl-rl's logger wrote the return, the entropy and the env's success to tensorboard.
    tags = _scalar_tags(tmp_path / "ppo")
    assert {"Train/mean_reward", "Loss/entropy", "/trial/return", "/trial/success"} <= tags
    path = save_policy(tmp_path / "policy.pt", runner)
    loaded = load_policy(path, env)
    obs = env.get_observations()
    a, b = policy_actions(runner, obs), policy_actions(loaded, obs)
    assert a.shape == (2, RESIDUAL_DIM)
    torch.testing.assert_close(a, b, atol=0, rtol=0)
    for k, v in runner.alg.actor.state_dict().items():
        torch.testing.assert_close(v, loaded.alg.actor.state_dict()[k])
    # Envs that would read the actions otherwise refuse the policy (checked before any network is built).
    other = {"device": env.device, "contact_frame": "rim", "action_mapping": env.action_mapping}
    with pytest.raises(ValueError, match="'rim' contact frame"):
        load_policy(path, SimpleNamespace(**{**other, "contact_frame": "world"}))
    with pytest.raises(ValueError, match="mapped by"):
        load_policy(path, SimpleNamespace(**{**other, "action_mapping": ActionMapping(max_angle=0.2)}))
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


class QuadraticBandit:
    """An env stand-in for the optimizers' plumbing without physics: reward ``-|a - target|^2``."""

    def __init__(self, num_envs: int, target: torch.Tensor):
        self.num_envs, self.target, self.device = num_envs, target, torch.device("cpu")
        self.action_mapping, self.contact_frame = ActionMapping(), "rim"
        self.num_actions = self.action_mapping.dim
        self.steps = 0

    def get_observations(self):
        from tensordict import TensorDict

        return TensorDict({"policy": torch.zeros(self.num_envs, OBS_DIM)}, batch_size=[self.num_envs])

    def step(self, actions):
        reward = -(actions - self.target).square().sum(1)
        self.steps += 1
        log = {"/trial/return": reward.mean(), "/trial/success": (reward > -0.01).float().mean()}
        return self.get_observations(), reward, torch.ones(self.num_envs), {"log": log}


def test_cem_finds_the_best_residual_and_round_trips(tmp_path):
    target = torch.linspace(-0.5, 0.5, RESIDUAL_DIM)
    bandit = QuadraticBandit(64, target)
    policy = train_cem(bandit, 2, log_dir=tmp_path / "cem")
    assert policy.generations == 2 and bandit.steps == 2
    policy = train_cem(bandit, 28, policy=policy, log_dir=tmp_path / "cem")  # continued: 30 in all
    assert policy.generations == 30
    assert float((policy.mean - target).abs().max()) < 0.05  # from the zero action to the optimum
    records = [json.loads(line) for line in (tmp_path / "cem" / "log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in records] == list(range(1, 31)) and {r["split"] for r in records} == {"cem"}
    assert records[-1]["return"] > records[0]["return"] and records[-1]["entropy"] < records[0]["entropy"]
    assert records[-1]["entropy"] == pytest.approx(policy.entropy)
    assert {"cem/return", "cem/success", "cem/entropy"} <= _scalar_tags(tmp_path / "cem")
    path = save_policy(tmp_path / "cem.pt", policy, info={"iterations_done": 30})
    loaded = load_policy(path, bandit)
    assert isinstance(loaded, CEMPolicy) and loaded.generations == 30
    assert loaded.dualwarp_info == {"iterations_done": 30}
    obs = bandit.get_observations()
    torch.testing.assert_close(policy_actions(loaded, obs), policy_actions(policy, obs), atol=0, rtol=0)
    torch.testing.assert_close(policy_actions(loaded, obs), policy.mean.expand(64, -1))
    torch.testing.assert_close(loaded.std, policy.std)
    # One generation of a single elite: mean and std move halfway (smoothing 0.5) to it.
    fresh = CEMPolicy(ActionMapping())
    drawn = fresh.draw(4, torch.Generator().manual_seed(0))
    fresh.update(drawn, torch.tensor([0.0, 3.0, 1.0, 2.0]))  # elite fraction 0.1 of 4: one trial
    torch.testing.assert_close(fresh.mean, 0.5 * drawn[1])
    torch.testing.assert_close(fresh.std, torch.full((RESIDUAL_DIM,), 0.15))
    with pytest.raises(ValueError, match="mapping"):
        train_cem(SimpleNamespace(action_mapping=ActionMapping(kind="rot6d"), contact_frame="rim",
                                  device="cpu"), 1, policy=policy)


def test_ppo_cut_off_resumes_and_the_record_keeps_every_time(source, tmp_path, monkeypatch):
    import dualwarp.rl.collect as rc

    monkeypatch.setattr(rc, "_prior_trials", lambda base, cfg, rl_dir, log: SimpleNamespace(count=2))
    monkeypatch.setattr(rc, "train_prior", lambda prior, data, config, checkpoint_dir: {"critic_loss": 0.5})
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
        # The 6D mapping: it can point the grippers away from the rims (an invalid trial).
        cfg = RLSamplerConfig(prior="geometric", actions="rot6d")
        rl = RLRoundSource(base, GeometricPrior(), SimpleNamespace(), config=cfg)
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


def test_ppo_trains_without_tensorboard_installed(env, tmp_path, monkeypatch):
    """A machine with torch but no tensorboard (a bare GPU image) still makes a runner: no logs."""
    import importlib.util

    import dualwarp.rl.policy as policy

    real = importlib.util.find_spec
    monkeypatch.setattr(policy.importlib.util, "find_spec",
                        lambda name, *a: None if name == "tensorboard" else real(name, *a))
    with pytest.warns(UserWarning, match="tensorboard is not installed"):
        runner = make_runner(env, log_dir=tmp_path / "ppo")
    assert runner.logger.log_dir is None and not (tmp_path / "ppo").exists()


def test_the_samplers_ppo_settings_reach_the_runner(source, tmp_path, monkeypatch):
    """``data.rl.ppo`` (PPOConfig) is what the sampler's PPO runner is built with."""
    import dualwarp.rl.collect as rc
    from dualwarp.config import ConfigError, set_path
    from dualwarp.rl.policy import PPOConfig

    monkeypatch.setattr(rc, "_prior_trials", lambda base, cfg, rl_dir, log: SimpleNamespace(count=2))
    monkeypatch.setattr(rc, "train_prior", lambda prior, data, config, checkpoint_dir: {"critic_loss": 0.5})
    built = []
    real_make_runner = rc.make_runner

    def recording_make_runner(env, config=None, **kwargs):
        built.append(config)
        return real_make_runner(env, config, **kwargs)

    monkeypatch.setattr(rc, "make_runner", recording_make_runner)
    cfg = set_path(RLSamplerConfig(ppo_iterations=1), "ppo.learning_rate", "1e-4")
    cfg = set_path(cfg, "ppo.hidden_dims", "32,16")
    rc.prepare_sampler(source, tmp_path, config=cfg, log=lambda line: None)
    (config,) = built
    assert config["algorithm"]["learning_rate"] == 1e-4
    assert config["actor"]["hidden_dims"] == [32, 16] == config["critic"]["hidden_dims"]
    assert PPOConfig().runner_config()["algorithm"]["learning_rate"] == 3e-4
    with pytest.raises(ConfigError, match="ppo.init_std"):
        set_path(RLSamplerConfig(), "ppo.init_std", "0")
    with pytest.raises(ValueError, match="hidden_dims"):
        PPOConfig(hidden_dims=())


def test_the_rl_manifest_names_ppo_only_where_it_differs_and_keeps_no_blocked_draws():
    """An RL dataset of before data.rl.ppo resumes (its manifest's rl section has no "ppo"), and the
    RL rounds, which keep no blocked draws, record keep_spawn_contacts 0."""
    from dataclasses import replace

    import dualwarp.rl.collect as rc
    from dualwarp.rl.policy import PPOConfig

    source = rc.RLRoundSource.__new__(rc.RLRoundSource)
    base_config = {"source": "engine", "points": 64, "keep_spawn_contacts": 0.25}
    source.base = SimpleNamespace(config=lambda: base_config)
    source.prior = SimpleNamespace(describe=lambda: "geometric")
    source.policy_id = "sha"
    source.cfg = RLSamplerConfig()
    config = source.config()
    assert "ppo" not in config["rl"] and config["keep_spawn_contacts"] == 0.0 and config["source"] == "rl"
    source.cfg = replace(RLSamplerConfig(), ppo=PPOConfig(learning_rate=1e-4))
    assert source.config()["rl"]["ppo"]["learning_rate"] == 1e-4
