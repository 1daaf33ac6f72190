"""Recovery training: credit assignment on scripted episodes with known handoffs (outcome and handoff penalty
on the last recovery transition), only recovery steps in the buffer, open transitions carried to the next
batch, GAE per decision against a hand computation, the reward terms against the paper's equations, and the
stage (train, resume) and the switching controller on the evaluation stage."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

from dugmr import rewards
from dugmr.recovery import TransitionAssembler, semi_mdp_advantage
from dugmr.rewards import RECOVERY_TERMS, RecoveryRewardConfig

sys.path.insert(0, str(Path(__file__).parent))
from rvf_util import compose_cfg, make_nominal_checkpoint, make_rvf_artifacts  # noqa: E402

T = {name: i for i, name in enumerate(RECOVERY_TERMS)}
OWN = {"risk": 0.1, "clearance": -0.01, "forward": -0.02, "reg": -0.03}  # a decision step's own terms
OWN_SUM = sum(OWN.values())


def _obs(values: list[float]) -> TensorDict:
    return TensorDict({"observation": {"x": torch.tensor(values)[:, None]}}, batch_size=[len(values)])


def _script(asm: TransitionAssembler, plan: list[list[tuple[bool, str | None]]]) -> None:
    """``plan[t][b] = (recovery?, end)`` with end in {None, 'success', 'collision', 'timeout'}. Observation
    value 10 t + b at step t; the final observation of an ending step is 10 t + b + 0.5."""
    b = len(plan[0])
    for t, row in enumerate(plan):
        rec = torch.tensor([r for r, _ in row])
        ends = [e for _, e in row]
        flag = {k: torch.tensor([e == k for e in ends]) for k in ("success", "collision", "timeout")}
        done = flag["success"] | flag["collision"] | flag["timeout"]
        obs = _obs([10.0 * t + i for i in range(b)])
        nxt = _obs([10.0 * t + i + (0.5 if ends[i] else 10.0) for i in range(b)])
        terms = {k: torch.full((b,), v) for k, v in OWN.items()}
        asm.step(
            obs,
            rec,
            torch.full((b, 2), 0.1),
            torch.full((b,), -1.0),
            terms,
            nxt,
            done,
            flag["success"],
            flag["collision"],
            flag["timeout"],
            t=t,
        )


N, R = (False, None), (True, None)


def test_credit_assignment_on_scripted_handoffs():
    asm = TransitionAssembler(3)
    plan = [
        # env 0: nominal, two decisions, handoff, nominal continuation ends in a collision (a failed handoff)
        # env 1: decision, handoff, nominal for two steps, a new trigger whose step times out
        # env 2: decision, handoff, the nominal continuation reaches the goal
        [N, R, R],
        [R, N, N],
        [R, N, (False, "success")],
        [N, (True, "timeout"), N],
        [(False, "collision"), N, N],
    ]
    _script(asm, plan)
    out = asm.pop()
    assert out is not None
    # only the decisions are transitions, in (env, t) order
    assert [(int(e), int(t)) for e, t in zip(out["env"], out["t"], strict=True)] == [
        (0, 1),
        (0, 2),
        (1, 0),
        (1, 3),
        (2, 0),
    ]
    x = out["observation", "x"].reshape(-1).tolist()
    nx = out["next", "observation", "x"].reshape(-1).tolist()
    assert x == [10.0, 20.0, 1.0, 31.0, 2.0]
    # successors: the next decision's observation, or the final observation of the episode
    assert nx == [20.0, 40.5, 31.0, 31.5, 22.5]
    assert out["next", "done"].reshape(-1).tolist() == [False, True, False, True, True]
    assert out["next", "terminated"].reshape(-1).tolist() == [False, True, False, False, True]  # timeout: bootstrapped
    assert out["continuation"].tolist() == [0, 2, 2, 0, 2]
    assert out["handoff_end"].tolist() == [False, True, False, False, True]
    r = out["next", "reward"].reshape(-1)
    cfg = RecoveryRewardConfig()
    want = [OWN_SUM, OWN_SUM + cfg.collision + cfg.handoff, OWN_SUM, OWN_SUM + cfg.timeout, OWN_SUM + cfg.goal]
    assert torch.allclose(r, torch.tensor(want))
    terms = out["terms"]
    assert terms[1, T["handoff"]] == cfg.handoff and terms[4, T["handoff"]] == 0.0  # success: no handoff failure
    assert terms[3, T["handoff"]] == 0.0  # the episode ended under recovery: no handoff


def test_open_transitions_wait_for_the_next_batch():
    asm = TransitionAssembler(1)
    _script(asm, [[R], [R]])  # decision 0 closed by decision 1; decision 1 still open
    first = asm.pop()
    assert first is not None and first["t"].tolist() == [0]
    assert asm.pop() is None
    _script(asm, [[N], [(False, "timeout")]])  # the continuation of decision 1 times out
    second = asm.pop()
    assert second is not None and second["t"].tolist() == [1]
    assert second["observation", "x"].item() == 10.0  # recorded in the first script, at its t = 1
    cfg = RecoveryRewardConfig()
    assert second["next", "reward"].item() == pytest.approx(OWN_SUM + cfg.timeout + cfg.handoff)


def test_gae_per_decision_matches_a_hand_computation():
    asm = TransitionAssembler(2)
    _script(asm, [[R, R], [R, N], [(False, "collision"), N], [N, R]])
    batch = asm.pop()  # env 0: d0 -> d1 -> collision after one nominal step; env 1: d0 -> d3 (d3 still open)
    assert batch is not None
    critic = TensorDictModule(lambda x: 0.1 * x, in_keys=[("observation", "x")], out_keys=["state_value"])
    g, lam = 0.9, 0.8
    semi_mdp_advantage(batch, critic, g, lam)
    v = 0.1 * batch["observation", "x"].reshape(-1)
    nv = 0.1 * batch["next", "observation", "x"].reshape(-1)
    r = batch["next", "reward"].reshape(-1)
    # env 0: [t0, t1]; t1 ends in a collision (no bootstrap); env 1: [t0] bootstrapped (its successor is open)
    d1 = r[1] - v[1]
    d0 = r[0] + g * nv[0] - v[0]
    e0 = r[2] + g * nv[2] - v[2]
    want = torch.stack([d0 + g * lam * d1, d1, e0])
    assert torch.allclose(batch["advantage"].reshape(-1), want, atol=1e-6)
    assert torch.allclose(batch["value_target"].reshape(-1), want + v, atol=1e-6)


def test_recovery_reward_terms_equal_the_equations():
    cfg = RecoveryRewardConfig()
    assert float(rewards.recovery_risk(torch.tensor(0.8), torch.tensor(0.5), cfg)) == pytest.approx(0.3)
    k = torch.tensor([0.0, 0.175, 0.35, 1.0])
    assert torch.allclose(rewards.recovery_clearance(k, cfg), torch.tensor([-0.25, -0.0625, 0.0, 0.0]))
    v = torch.tensor([0.2, 0.2, 0.0, 0.1])
    assert torch.allclose(
        rewards.recovery_forward(torch.tensor([0.3, 0.35, 0.1, 0.0]), v, cfg), torch.tensor([-0.04, 0.0, 0.0, -0.02])
    )
    a, prev = torch.tensor([[1.0, -1.0]]), torch.tensor([[0.0, 0.0]])
    assert float(rewards.recovery_regularization(a, prev, cfg)) == pytest.approx(-0.01 - 0.005 * 2 - 0.01 * 2)
    out = rewards.recovery_terminal(
        torch.tensor([True, False]), torch.tensor([False, True]), torch.tensor([False, False]), cfg
    )
    assert out["goal"].tolist() == [8.0, 0.0] and out["collision"].tolist() == [0.0, -12.0]


# --- the stage on a tiny config ---------------------------------------------------------------------------

STAGE = [
    "stage=recovery",
    "stage.num_envs=4",
    "stage.frames_per_batch=32",
    "stage.ppo.minibatch_size=16",
    "stage.ppo.epochs=1",
    "stage.eval.episodes=4",
    "stage.eval.every=1",
    "stage.eval.max_steps=40",
    "stage.checkpoint.every=1",
    "stage.num_threads=1",
    "stage.progress=false",
]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    run = tmp_path_factory.mktemp("dugm_r")
    make_nominal_checkpoint(run)
    make_rvf_artifacts(run, logit_bias=0.0, eps_on=0.5, eps_return=0.25)  # score 0.5 everywhere: always recovery
    return run


def test_recovery_stage_trains_and_resumes(run_dir):
    from dugmr.artifacts import load_checkpoint
    from dugmr.stages import recovery_ppo

    cfg = compose_cfg(run_dir, *STAGE, "stage.total_frames=64")
    out = recovery_ppo.run(cfg)
    assert out["updates"] == 2 and out["frames"] >= 64
    ck = load_checkpoint(run_dir / "recovery.pt")
    assert ck["stage"] == "recovery" and ck["observation"] == "ogm" and ck["eps_on"] == 0.5
    rows = [json.loads(line) for line in (run_dir / "recovery" / "metrics.jsonl").read_text().splitlines()]
    assert [r["updates"] for r in rows] == [1, 2]
    assert rows[0]["train/recovery_fraction"] == pytest.approx(1.0)  # the score never leaves the recovery band
    assert "baseline/SR" in rows[0] and "eval/recovery_fraction" in rows[0]
    for name in RECOVERY_TERMS:
        assert f"reward/{name}" in rows[0]
    # a longer budget continues from the checkpoint (updates 3..) instead of starting over
    out = recovery_ppo.run(compose_cfg(run_dir, *STAGE, "stage.total_frames=96"))
    assert out["updates"] == 3
    rows = [json.loads(line) for line in (run_dir / "recovery" / "metrics.jsonl").read_text().splitlines()]
    assert [r["updates"] for r in rows] == [1, 2, 3]


def test_recovery_stage_refuses_missing_thresholds(run_dir, tmp_path):
    from dugmr.stages import recovery_ppo

    cfg = compose_cfg(run_dir, *STAGE, f"stage.thresholds={tmp_path / 'none.json'}")
    with pytest.raises(FileNotFoundError, match="stage.thresholds"):
        recovery_ppo.run(cfg)


def test_switching_controller_on_the_evaluation_stage(run_dir, tmp_path):
    from dugmr.stages import evaluate

    if not (run_dir / "recovery.pt").is_file():  # run alone: a recovery policy as the stage would write it
        from dugmr.artifacts import atomic_save, load_checkpoint

        atomic_save(load_checkpoint(run_dir / "nominal.pt") | {"stage": "recovery"}, run_dir / "recovery.pt")
    cfg = compose_cfg(
        tmp_path,
        "stage=evaluate",
        "controller=dugm_r",
        f"controller.run={run_dir}",
        "benchmark=procedural",
        "benchmark.episodes=3",
        "benchmark.seeds=[0]",
        "benchmark.max_steps=40",
        "stage.progress=false",
    )
    summary = evaluate.run(cfg)
    assert summary["episodes"] == 3
    recs = [json.loads(line) for line in (tmp_path / "episodes.jsonl").read_text().splitlines()]
    assert all(r["recovery_steps"] == r["steps"] for r in recs)  # always in the recovery band


def test_collector_returns_a_short_batch_or_fails_when_the_rvf_never_triggers(run_dir):
    from omegaconf import OmegaConf

    from dugmr.artifacts import load_policy, load_rvf
    from dugmr.models import make_actor
    from dugmr.recovery import RecoveryCollector
    from dugmr.stages.nominal_ppo import build_env

    cfg = OmegaConf.load(run_dir / "config.yaml")
    env = build_env(cfg, 4, 0, exclude=["scan", "tracks", "truth", "final_goal"])
    nominal = load_policy(run_dir / "nominal.pt", "ogm", env)
    rvf = load_rvf(run_dir / "rvf.pt")  # score 0.5 everywhere
    recovery = make_actor(env.observation_spec, env.action_spec, cfg.model)
    always = RecoveryCollector(env, nominal, recovery, rvf, eps_on=0.5, eps_return=0.25)
    batch, stats = always.collect(100, max_env_steps=8)  # 2 control steps of 4 envs: 4 closed decisions
    assert stats["starved"] and stats["steps"] == 8 and int(batch.batch_size[0]) >= 4
    never = RecoveryCollector(env, nominal, recovery, rvf, eps_on=0.9, eps_return=0.25)
    with pytest.raises(RuntimeError, match="rarely reaches eps_on"):
        never.collect(10, max_env_steps=40)
    env.close()


def test_an_interrupted_recovery_run_resumes_to_the_uninterrupted_rows(tmp_path, monkeypatch):
    """The switch's state (mode, scores, open decisions) and the env's are in the checkpoint: a resumed run
    logs the same rows as an uninterrupted one (time/* aside)."""
    from dugmr.stages import recovery_ppo

    dirs = []
    for name in ("whole", "part"):
        d = tmp_path / name
        d.mkdir()
        make_nominal_checkpoint(d)
        make_rvf_artifacts(d, logit_bias=0.0, eps_on=0.5, eps_return=0.25)
        dirs.append(d)
    args = [*STAGE, "stage.total_frames=96", "stage.eval.every=2", "stage.eval.max_steps=10"]
    recovery_ppo.run(compose_cfg(dirs[0], *args))
    real = recovery_ppo.RecoveryPPO.plot
    calls = {"n": 0}

    def stop_after_second(self, rows, final):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt
        return real(self, rows, final)

    monkeypatch.setattr(recovery_ppo.RecoveryPPO, "plot", stop_after_second)
    with pytest.raises(KeyboardInterrupt):
        recovery_ppo.run(compose_cfg(dirs[1], *args))
    monkeypatch.setattr(recovery_ppo.RecoveryPPO, "plot", real)
    recovery_ppo.run(compose_cfg(dirs[1], *args))

    def rows(d):
        lines = (d / "recovery" / "metrics.jsonl").read_text().splitlines()
        return [{k: v for k, v in json.loads(x).items() if not k.startswith("time/")} for x in lines]

    a, b = rows(dirs[0]), rows(dirs[1])
    assert [r["updates"] for r in b] == [1, 2, 3]
    for ra, rb in zip(a, b, strict=True):
        assert ra == rb, {k: (ra.get(k), rb.get(k)) for k in ra if ra.get(k) != rb.get(k)}
