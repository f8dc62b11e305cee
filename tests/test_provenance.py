"""ops/provenance.py: what a result records of where it was computed."""
from __future__ import annotations

from quadflock.ops import provenance as P


def test_environment_names_revision_versions_and_cpu():
    env = P.environment()
    assert env["git_revision"] is None or len(env["git_revision"].split("-")[0]) == 40
    assert env["versions"]["numpy"] and env["versions"]["mujoco"] and env["versions"]["python"].count(".") == 2
    cpu = env["cpu"]
    assert cpu["machine"] and cpu["cores"] >= 1 and set(cpu["simd"]) <= set(P.SIMD_FLAGS)


def test_environment_id_is_stable_and_follows_every_field():
    env = P.environment()
    a = P.environment_id(env)
    assert a == P.environment_id(P.environment()) and len(a) == 12
    other = {**env, "cpu": {**env["cpu"], "simd": [*env["cpu"]["simd"], "x"]}}
    assert P.environment_id(other) != a
    assert P.differences(env, other) == ["cpu.simd"]
    assert P.differences(env, {**env, "git_revision": "0" * 40}) == (["git_revision"] if env["git_revision"] != "0" * 40 else [])
