"""The shim (DESIGN.md "Contracts": a malformed or non-finite message is dropped and counted,
never acted on): LowCmd validation, torque computation, damping; and end to end, a bad
LowCmd on the bus during a run is counted in summary.json while the robot stands."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import scenario_dict
from quadflock.common import a1, msgs
from quadflock.common.config import ScenarioConfig, load_robot
from quadflock.simhost.shim import Command, RobotShim

TAU_LIMIT = np.asarray(a1.torque_limits(), float)
KD_DAMP = 5.0
SETTINGS = settings(derandomize=True, database=None, deadline=None, max_examples=300)


def shim(robot_id: int = 1) -> RobotShim:
    return RobotShim(robot_id, TAU_LIMIT, KD_DAMP)


def lowcmd(tick=0, robot_id=1, tau=None, q_des=None, dq_des=None, kp=None, kd=None) -> bytes:
    z = np.zeros(12)
    m = msgs.cls("LowCmd")(tick=tick, robot_id=robot_id, tau=z if tau is None else np.asarray(tau, float),
                           q_des=z if q_des is None else np.asarray(q_des, float),
                           dq_des=z if dq_des is None else np.asarray(dq_des, float),
                           kp=np.full(12, 60.0) if kp is None else np.asarray(kp, float),
                           kd=np.full(12, 2.0) if kd is None else np.asarray(kd, float))
    return msgs.encode(m, "LowCmd")


def _with(k: int, v: float, base: float = 0.0) -> np.ndarray:
    a = np.full(12, base)
    a[k] = v
    return a


BAD = {
    "nan-tau": lowcmd(tick=1, tau=_with(3, np.nan)),
    "inf-tau": lowcmd(tick=1, tau=_with(0, np.inf)),
    "nan-q_des": lowcmd(tick=1, q_des=_with(11, np.nan)),
    "inf-dq_des": lowcmd(tick=1, dq_des=_with(5, -np.inf)),
    "inf-kp": lowcmd(tick=1, kp=_with(2, np.inf, 60.0)),
    "inf-kd": lowcmd(tick=1, kd=_with(7, np.inf, 2.0)),
    "nan-kd": lowcmd(tick=1, kd=_with(7, np.nan, 2.0)),
    "negative-kp": lowcmd(tick=1, kp=_with(4, -1.0, 60.0)),
    "negative-kd": lowcmd(tick=1, kd=_with(9, -0.5, 2.0)),
    "wrong-robot": lowcmd(tick=1, robot_id=2),
    "robot-zero": lowcmd(tick=1, robot_id=0),
    "garbage": b"\x00\x01\x00\x00" + bytes(range(200)),
    "empty": b"",
    "truncated": lowcmd(tick=1)[:-8],
    "oversized": lowcmd(tick=1) + b"\x00" * 64,
    "lowstate-bytes": b"",  # filled below: another type's payload on the lowcmd topic
}


def _lowstate_bytes() -> bytes:
    z = np.zeros(12)
    m = msgs.cls("LowState")(tick=1, sim_time=0.001, robot_id=1, q=z, dq=z, tau_est=z,
                             imu_quaternion=np.array([1.0, 0, 0, 0]), imu_gyroscope=np.zeros(3),
                             imu_accelerometer=np.zeros(3), foot_contact=np.ones(4, bool), foot_force=np.zeros(4))
    return msgs.encode(m, "LowState")


BAD["lowstate-bytes"] = _lowstate_bytes()


# --------------------------------------------------------------------------- validation
def test_good_lowcmd_is_kept():
    s = shim()
    s.offer(lowcmd(tick=4, tau=np.arange(12.0)))
    assert s.latest is not None and s.latest.tick == 4 and s.received == 1 and s.rejected == 0
    np.testing.assert_array_equal(s.latest.tau, np.arange(12.0))
    assert s.has_tick(4) and not s.has_tick(5)


@pytest.mark.parametrize("case", list(BAD))
def test_bad_lowcmd_is_rejected_counted_and_ignored(case):
    s = shim()
    s.offer(lowcmd(tick=0, tau=np.full(12, 1.0)))
    before = s.latest
    s.offer(BAD[case])
    assert s.rejected == 1, case
    assert sum(s.reject_reasons.values()) == 1
    assert s.latest is before  # never acted on
    assert s.received == 1
    np.testing.assert_array_equal(s.latest.tau, np.full(12, 1.0))
    assert not s.has_tick(1)


def test_reject_reasons_name_the_field():
    s = shim()
    for case in ("nan-tau", "inf-kp", "negative-kp", "wrong-robot", "garbage"):
        s.offer(BAD[case])
    assert s.rejected == 5
    assert s.latest is None
    assert s.reject_reasons == {"LowCmd.tau": 1, "LowCmd.kp": 1, "LowCmd.kp/kd": 1, "LowCmd.robot_id": 1,
                                "LowCmd": 1}


def test_rejection_counts_accumulate_and_good_commands_still_flow():
    s = shim()
    for k in range(10):
        s.offer(BAD["nan-tau"])
        s.offer(lowcmd(tick=k))
        assert s.has_tick(k)
    assert s.rejected == 10 and s.received == 10


def test_older_tick_does_not_replace_newer():
    s = shim()
    s.offer(lowcmd(tick=5))
    s.offer(lowcmd(tick=3))
    assert s.latest.tick == 5
    s.offer(lowcmd(tick=5, tau=np.ones(12)))  # a resend of the same tick replaces it
    assert s.latest.tick == 5 and s.latest.tau[0] == 1.0


def test_future_tick_lowcmd_does_not_shadow_real_commands():
    s = shim()
    s.begin_tick(7)  # the sim loop publishes LowState 7
    s.offer(lowcmd(tick=2**63, tau=np.full(12, 30.0)))
    s.offer(lowcmd(tick=7))
    assert s.has_tick(7)
    assert s.rejected == 1 and any("tick" in r for r in s.reject_reasons)


# --------------------------------------------------------------------------- torques
def _apply(s: RobotShim, cmd: Command) -> None:
    s.applied, s.damping = cmd, False


def _cmd(tau, q_des, dq_des, kp, kd, tick=0) -> Command:
    return Command(tick, *(np.asarray(v, float) for v in (tau, q_des, dq_des, kp, kd)))


def test_damping_mode_gives_minus_kd_dq():
    s = shim()
    rng = np.random.default_rng(0)
    q, dq = rng.normal(size=12), rng.normal(size=12)
    np.testing.assert_array_equal(s.torques(q, dq), -KD_DAMP * dq)  # default: damping, nothing applied
    s.offer(lowcmd(tick=0, tau=np.full(12, 3.0)))
    s.applied = s.latest
    assert s.damping
    np.testing.assert_array_equal(s.torques(q, dq), -KD_DAMP * dq)  # a command is there, but damping wins
    fast = np.full(12, 100.0)
    np.testing.assert_array_equal(s.torques(q, fast), -TAU_LIMIT)  # clipped to the motor limits


def test_pd_law_as_unitree_lowcmd():
    s = shim()
    rng = np.random.default_rng(1)
    tau, q_des, dq_des, q, dq = (rng.normal(size=12) for _ in range(5))
    kp, kd = rng.uniform(0, 10, 12), rng.uniform(0, 1, 12)
    _apply(s, _cmd(tau, q_des, dq_des, kp, kd))
    expect = np.clip(tau + kp * (q_des - q) + kd * (dq_des - dq), -TAU_LIMIT, TAU_LIMIT)
    np.testing.assert_allclose(s.torques(q, dq), expect, rtol=0, atol=1e-12)


def test_torque_limits_are_the_urdf_efforts():
    assert TAU_LIMIT.shape == (12,) and (TAU_LIMIT > 0).all() and np.isfinite(TAU_LIMIT).all()


huge = st.floats(min_value=-1e308, max_value=1e308, allow_nan=False, allow_infinity=False)
gain = st.floats(min_value=0.0, max_value=1e308, allow_nan=False, allow_infinity=False)
vec = lambda el: st.lists(el, min_size=12, max_size=12)  # noqa: E731


@SETTINGS
@given(tau=vec(huge), q_des=vec(huge), dq_des=vec(huge), kp=vec(gain), kd=vec(gain), q=vec(huge), dq=vec(huge),
       damping=st.booleans())
def test_torques_finite_and_within_limits_for_huge_finite_inputs(tau, q_des, dq_des, kp, kd, q, dq, damping):
    s = shim()
    _apply(s, _cmd(tau, q_des, dq_des, kp, kd))
    s.damping = damping
    with np.errstate(all="ignore"):
        out = s.torques(np.array(q), np.array(dq))
    assert out.shape == (12,)
    assert np.isfinite(out).all()
    assert (np.abs(out) <= TAU_LIMIT).all()


def test_torques_overflow_falls_back_to_damping():
    s = shim()
    _apply(s, _cmd(np.full(12, 1e308), np.full(12, 1e308), np.zeros(12), np.full(12, 1e308), np.zeros(12)))
    dq = np.linspace(-1, 1, 12)
    with np.errstate(all="ignore"):
        out = s.torques(np.full(12, -1e308), dq)
    np.testing.assert_array_equal(out, np.clip(-KD_DAMP * dq, -TAU_LIMIT, TAU_LIMIT))


@SETTINGS
@given(tau=vec(huge), kp=vec(gain), kd=vec(gain))
def test_accepted_wire_commands_give_bounded_torques(tau, kp, kd):
    """Through the gate: whatever offer() keeps turns into finite, bounded torques."""
    s = shim()
    with np.errstate(all="ignore"):
        s.offer(lowcmd(tick=0, tau=tau, kp=kp, kd=kd, q_des=np.full(12, 1e300)))
    if s.latest is None:
        assert s.rejected == 1
        return
    _apply(s, s.latest)
    with np.errstate(all="ignore"):
        out = s.torques(np.zeros(12), np.ones(12))
    assert np.isfinite(out).all() and (np.abs(out) <= TAU_LIMIT).all()


# --------------------------------------------------------------------------- end to end, in-process
def test_bad_lowcmd_injected_during_a_run_is_counted_and_the_robot_stands(tmp_path, monkeypatch):
    """run_inprocess has no hook for a third participant, so the bus it creates is wrapped to carry an injector
    that answers LowState k of robot 1 (before the agent does) with bad LowCmds."""
    import json

    from quadflock.common.keys import Keys
    from quadflock.common.transport import InprocBus, InprocTransport
    from quadflock.ops import inprocess

    team = "inject"
    keys = Keys(team)
    injected = {1: 0, 2: 0}
    bad_for_1 = [BAD[c] for c in ("nan-tau", "inf-kp", "negative-kp", "wrong-robot", "garbage")]
    bad_for_2 = lowcmd(tick=0, robot_id=2, tau=_with(0, np.nan))

    def bus_with_injector() -> InprocBus:
        bus = InprocBus()
        inj = InprocTransport(bus)
        pub1, pub2 = inj.publisher(keys.lowcmd(1)), inj.publisher(keys.lowcmd(2))

        def on_state(_key: str, payload: bytes) -> None:
            ls = msgs.decode(payload, "LowState")
            tick, robot = int(ls.tick), int(ls.robot_id)
            if robot == 1 and tick in (300, 301, 302, 303, 304):
                pub1(bad_for_1[tick - 300])
                injected[1] += 1
            if robot == 2 and tick == 500:
                pub2(bad_for_2)
                injected[2] += 1

        inj.subscribe(keys.lowstate(1), on_state)
        inj.subscribe(keys.lowstate(2), on_state)
        return bus

    monkeypatch.setattr(inprocess, "InprocBus", bus_with_injector)
    scn = ScenarioConfig.model_validate(scenario_dict(duration_s=1.0))
    summary = inprocess.run_inprocess(scn, load_robot("a1"), tmp_path, team=team)
    assert injected == {1: 5, 2: 1}
    on_disk = json.loads((tmp_path / "summary.json").read_text())
    for s in (summary, on_disk):
        assert s["rejected_messages"]["lowcmd"] == 6
        assert s["agents"]["1"]["rejected_commands"] == 5
        assert s["agents"]["2"]["rejected_commands"] == 1
        assert s["deadline_misses"] == 0  # the good commands still arrived, in time
        assert s["completed"] and s["success"]
        for i in ("1", "2"):
            a = s["agents"][i]
            assert not a["fell"] and a["damped_at_s"] is None
            assert 0.25 <= a["min_trunk_height_m"] <= a["max_trunk_height_m"] <= 0.32
