"""``quadflock bench simhost``: the sim-host's per-step parts without agents."""
from quadflock.bench import simhost


def test_bench_simhost_reports_each_part_and_the_own_time():
    r = simhost.run(steps=20, repeats=1)
    for k in ("step_once_us", "mj_step_us", "measure_us", "publish_robot_us"):
        assert r[k] > 0.0, (k, r)
    assert r["own_us"] == round(r["step_once_us"] - r["mj_step_us"], 2) or abs(
        r["own_us"] - (r["step_once_us"] - r["mj_step_us"])) < 0.02
    assert r["config"]["agents"] == 2
