"""The contact model (common/contact.py): one friction cone, its CasADi rows, box bounds,
projection, violations, WBC rows and containment agree with each other."""
import casadi as ca
import numpy as np
import pytest

from quadflock.common.config import load_robot
from quadflock.common.contact import FrictionCone

MU, FZ = 0.6, 250.0


@pytest.mark.parametrize("shape", ["box", "diamond", "cone"])
def test_rows_projection_violation_and_containment_agree(shape):
    cone = FrictionCone(shape, MU, FZ)
    rng = np.random.default_rng(0)
    u = rng.normal(0.0, 80.0, (50, 12))
    u[:, 2::3] = rng.uniform(-20.0, 300.0, (50, 4))
    contacts = rng.random((50, 4)) > 0.3
    rows = ca.Function("rows", [U := ca.SX.sym("u", 12)], [cone.rows(U)])
    for uk, ck in zip(u, contacts):
        f = uk.reshape(4, 3)
        g = np.asarray(rows(uk)).ravel().reshape(4, cone.rows_per_leg)
        for leg in range(4):
            inside = cone.contains(f[leg], tol=1e-9)
            assert inside == bool((g[leg] <= 1e-9).all() and -1e-9 <= f[leg, 2] <= FZ + 1e-9)
    p = cone.project(u, contacts)
    v = cone.violation(p, contacts)
    assert max(v.values()) <= 1e-9
    assert all(cone.contains(f) for f in p.reshape(-1, 4, 3)[contacts])
    assert max(cone.violation(u, contacts).values()) > 1.0  # the raw forces do violate
    lb, ub = cone.bounds(contacts)
    assert np.all(p >= lb - 1e-12) and np.all(p <= ub + 1e-12)


@pytest.mark.parametrize("shape", ["box", "diamond"])
def test_wbc_rows_hold_exactly_the_cone(shape):
    cone = FrictionCone(shape, MU, FZ)
    C, l, u = cone.qp_rows(2)
    rng = np.random.default_rng(1)
    for _ in range(300):
        f = np.r_[rng.normal(0, 100, 2), rng.uniform(-10, 280), rng.normal(0, 100, 2), rng.uniform(-10, 280)]
        r = C @ f
        assert bool(np.all(r >= l - 1e-9) and np.all(r <= u + 1e-9)) == cone.contains(f.reshape(2, 3), tol=1e-9)


def test_box_and_diamond_differ_on_the_diagonal_and_bad_cones_are_refused():
    f = np.array([0.5, 0.5, 1.0])
    assert FrictionCone("box", MU, FZ).contains(f) and not FrictionCone("diamond", MU, FZ).contains(f)
    # the circle lies between them: inside the box, around the diamond
    assert not FrictionCone("cone", MU, FZ).contains(f)
    assert FrictionCone("cone", MU, FZ).contains(np.array([0.42, 0.42, 1.0]))
    assert not FrictionCone("diamond", MU, FZ).contains(np.array([0.42, 0.42, 1.0]))
    with pytest.raises(ValueError, match="linear rows"):
        FrictionCone("cone", MU, FZ).qp_rows(2)
    with pytest.raises(ValueError, match="cone shape"):
        FrictionCone("circle", MU, FZ)
    with pytest.raises(ValueError, match="mu and fz_max"):
        FrictionCone("box", 0.0, FZ)


def test_the_robot_config_gives_each_user_its_cone():
    rc = load_robot("a1")
    nm, wb = FrictionCone.from_config(rc.contact, "nmpc"), FrictionCone.from_config(rc.contact, "wbc")
    assert (nm.shape, wb.shape) == ("box", "diamond") and nm.mu == wb.mu == rc.contact.mu
    with pytest.raises(ValueError, match="user"):
        FrictionCone.from_config(rc.contact, "planner")


def test_the_old_nmpc_friction_fields_say_where_they_moved():
    from quadflock.common.config import ConfigError, apply_robot_overrides

    rc = load_robot("a1")
    with pytest.raises(ConfigError, match="moved to contact.nmpc_cone"):
        apply_robot_overrides(rc, {"nmpc": {"friction": "diamond"}}, "eval.json")
    out = apply_robot_overrides(rc, {"contact": {"nmpc_cone": "diamond"}}, "eval.json")
    assert FrictionCone.from_config(out.contact, "nmpc").shape == "diamond"


def test_the_circular_cone_is_the_nmpcs_only():
    from quadflock.common.config import ConfigError, apply_robot_overrides

    rc = load_robot("a1")
    out = apply_robot_overrides(rc, {"contact": {"nmpc_cone": "cone"}}, "--set")
    cone = FrictionCone.from_config(out.contact, "nmpc")
    assert cone.shape == "cone" and cone.rows_per_leg == 1
    with pytest.raises(ConfigError, match="wbc_cone"):
        apply_robot_overrides(rc, {"contact": {"wbc_cone": "cone"}}, "--set")


def test_an_nmpc_normal_force_floor_bounds_projects_and_counts_stance_feet_only():
    """contact.nmpc_fz_min_n = 15: the NMPC's cone bounds each stance foot's f_z to [15, fz_max], the
    projection lifts a lighter one to 15, a 10 N stance foot is a 5 N fz_bounds violation; swing legs
    stay 0 and the WBC's cone keeps its floor at 0. An RTI solve of a trot plans every stance foot
    at >= 15 N where 0 (off) plans some under it."""
    from quadflock.common.config import apply_robot_overrides

    rc = apply_robot_overrides(load_robot("a1"), {"contact": {"nmpc_fz_min_n": 15.0}}, "test")
    nm, wb = FrictionCone.from_config(rc.contact, "nmpc"), FrictionCone.from_config(rc.contact, "wbc")
    off = apply_robot_overrides(load_robot("a1"), {"contact": {"nmpc_fz_min_n": 0.0}}, "test")
    assert (nm.fz_min, wb.fz_min, FrictionCone.from_config(off.contact, "nmpc").fz_min) == (15.0, 0.0, 0.0)
    c = np.array([[True, False, True, False]])
    lb, ub = nm.bounds(c)
    assert lb.reshape(4, 3)[:, 2].tolist() == [15.0, 0.0, 15.0, 0.0] and ub.reshape(4, 3)[:, 2].tolist() == [250.0, 0, 250.0, 0]
    u = np.array([[0.0, 0.0, 10.0, 1.0, 0.0, 0.0, 0.0, 0.0, 20.0, 0.0, 0.0, 0.0]])
    assert nm.violation(u, c)["fz_bounds"] == pytest.approx(5.0) and wb.violation(u, c)["fz_bounds"] == 0.0
    p = nm.project(u, c).reshape(4, 3)
    assert p[:, 2].tolist() == [15.0, 0.0, 20.0, 0.0] and not p[1].any()
    with pytest.raises(ValueError, match="fz_min"):
        FrictionCone("box", MU, FZ, fz_min=FZ)
    from quadflock.common.config import ConfigError

    with pytest.raises(ConfigError, match="nmpc_fz_min_n"):  # a well-formed number no stance foot could carry
        apply_robot_overrides(load_robot("a1"), {"contact": {"nmpc_fz_min_n": 120.0}}, "test")


def test_the_normal_force_floor_holds_in_the_rti_plans_of_a_trot():
    from quadflock.bench.nmpc import run_team
    from quadflock.common.config import apply_robot_overrides

    def least_stance_fz(robot):
        import quadflock.agent.nmpc.facade as F

        seen = []
        orig = F.Nmpc._answer

        def answer(self, t0, out, args):
            f, c = np.asarray(out.u).reshape(-1, 4, 3)[..., 2], np.asarray(args[2], bool)
            seen.append(float(f[c].min()) if c.any() else np.inf)
            return orig(self, t0, out, args)

        F.Nmpc._answer = answer
        try:
            run_team(robot, [(0.0, 0.0, 0.0)], [(0.5, 0.2, 0.0)], seconds=1.0, solver="sqp_hpipm")
        finally:
            F.Nmpc._answer = orig
        return min(seen)

    base = apply_robot_overrides(load_robot("a1"), {"contact": {"nmpc_fz_min_n": 0.0}}, "test")
    floor = apply_robot_overrides(load_robot("a1"), {"contact": {"nmpc_fz_min_n": 15.0}}, "test")
    assert least_stance_fz(base) < 15.0 - 1e-3  # without the floor it does plan lighter stance feet
    assert least_stance_fz(floor) >= 15.0 - 1e-3
