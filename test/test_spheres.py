"""The sphere model of Baxter's collision geometry (baxter_sim.spheres) against coal's meshes, its gradients
against finite differences, and the collision term of the IK (real URDF, real coal, real dataset)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from baxter_sim.collision import SelfCollision
from baxter_sim.ik import BoneIK
from baxter_sim.retarget import human_bones
from baxter_sim.robot import load_baxter
from baxter_sim.spherefit import ARM_BULGE, FIELD_ERROR, along_axis, excess, surface_samples


@pytest.fixture(scope="module")
def model():
    robot = load_baxter()
    col = SelfCollision(robot)
    ik = BoneIK(robot, collision=col)
    # the reference: coal's distances on the meshes as Pinocchio loads them (OBBRSS), the checker's pairs
    gm = robot.collision_model.copy()
    for a, b in col.pairs:
        gm.addCollisionPair(pin.CollisionPair(a, b))
    return robot, col, ik, gm, gm.createData(), robot.model.createData()


def coal_distances(model, arm_q: np.ndarray) -> np.ndarray:
    robot, col, ik, gm, gd, data = model
    pin.updateGeometryPlacements(robot.model, data, gm, gd, ik.full_q(arm_q))
    return np.array([pin.computeDistance(gm, gd, k).min_distance for k in range(len(gm.collisionPairs))])


def dataset_configurations(ik: BoneIK, real_data, every: int = 100) -> list[np.ndarray]:
    """Every 4th frame of every ``every``-th clip, by the per-frame IK without the collision term (it goes into
    the body) and with it (it keeps near the body)."""
    from t2a_model.data import load_dataset

    raw = BoneIK(ik.robot)
    out = []
    for c in load_dataset(real_data).clips[::every]:
        seed = seed_c = None
        for k, b in enumerate(human_bones(c.action)):
            seed, seed_c = raw.solve(b, seed), ik.solve(b, seed_c)
            if k % 4 == 0:
                out += [seed, seed_c]
    return out


@pytest.mark.parametrize("half, radius", [((0.0, 0.0, 0.136), 0.06), ((0.0, 0.0, 0.023), 0.04),
                                           ((0.005, 0.007, 0.0565), None)])
def test_arm_spheres_cover_their_cylinder_or_box(half, radius):
    """The spheres of an arm object cover every point of its surface (sampled every 2 mm), and their radii
    exceed the object's cross-section (cylinder radius, box half diagonal) by at most ARM_BULGE."""
    import coal

    h = np.array(half)
    g = coal.Cylinder(radius, 2 * h[2]) if radius is not None else coal.Box(*(2 * h))
    c, r = along_axis(h, ARM_BULGE, radius)
    assert excess(surface_samples(g, 0.002), c, r) < 1e-9
    cross = radius if radius is not None else np.linalg.norm(np.sort(h)[:2])
    assert np.all(r <= cross + ARM_BULGE + 1e-12)


def test_sphere_distances_are_at_most_the_mesh_distances(model, real_data):
    """For every checked pair, the sphere distance (less the stated offsets: FIELD_ERROR for the torso and
    pedestal fields, 0 for spheres that cover their object) is at most coal's mesh distance, on random
    configurations and on dataset frames; and it is not far below it where the pair is near (within 3 cm: the model is
    no more conservative than the bulge and the field error), so that the collision term does not keep
    the arms needlessly far from the body."""
    robot, col, ik, *_ = model
    rng = np.random.default_rng(0)
    qs = [rng.uniform(ik.lower, ik.upper) for _ in range(60)] + dataset_configurations(ik, real_data)
    gaps, near_gaps = [], []
    for q in qs:
        d_mesh = coal_distances(model, q)
        d_sph = ik.spheres.object_distances(q)
        apart = d_mesh > 1e-4  # coal's distance is 0 (or a penetration depth) for pairs in contact
        gaps.append((d_sph - d_mesh)[apart])
        # tightness within 3 cm (the collision term acts within 5 cm; the fields are clamped at FIELD_PAD), where
        # the spheres are apart too: an arm object inside the torso has a positive coal
        # distance (the distance of a triangle mesh is to its triangles), a negative field distance
        near_gaps.append((d_sph - d_mesh)[apart & (d_mesh < 0.03) & (d_sph > 0.0)])
    gaps, near_gaps = np.concatenate(gaps), np.concatenate(near_gaps)
    assert gaps.max() <= 1e-6, f"a sphere distance exceeds its mesh distance by {gaps.max() * 1000:.2f} mm"
    assert len(near_gaps) > 200
    assert np.median(near_gaps) > -(ARM_BULGE + FIELD_ERROR), np.median(near_gaps)
    assert np.percentile(near_gaps, 5) > -2 * (ARM_BULGE + FIELD_ERROR), np.percentile(near_gaps, 5)


def test_a_pair_in_contact_has_a_negative_sphere_distance(model):
    """The other direction of the bound: where coal finds contact (margin 0), some sphere pair of it is below 0."""
    robot, col, ik, *_ = model
    rng = np.random.default_rng(1)
    seen = 0
    for _ in range(200):
        q = rng.uniform(ik.lower, ik.upper)
        if not col.in_collision(ik.full_q(q), margin=0.0):
            continue
        seen += 1
        names = set(col.colliding_pairs(ik.full_q(q), margin=0.0))
        d = ik.spheres.object_distances(q)
        for k, pair in enumerate(col.pair_names):
            if pair in names:
                assert d[k] <= 0.0, (pair, d[k])
    assert seen > 20


def test_gradients_equal_finite_differences(model, real_data):
    """d(distance)/d(joint angle) of every sphere pair within 0.1 m, from the compiled kinematics, against
    central differences (1e-6 rad), on random configurations and dataset frames."""
    robot, col, ik, *_ = model
    rng = np.random.default_rng(2)
    qs = [rng.uniform(ik.lower, ik.upper) for _ in range(20)] + dataset_configurations(ik, real_data, every=400)
    h, checked = 1e-6, 0
    for q in qs:
        k, d, g = ik.spheres.near(q, 0.1)
        for j in range(14):
            e = np.zeros(14)
            e[j] = h
            kp, dp, _ = ik.spheres.near(q + e, np.inf)
            km, dm, _ = ik.spheres.near(q - e, np.inf)
            fd = (dp[k] - dm[k]) / (2 * h)  # with limit inf every pair is returned, in order
            # the field is trilinear: its gradient jumps across cell faces, where a difference straddles one
            ok = np.abs(fd - g[:, j]) <= 1e-5 + 1e-4 * np.abs(g[:, j])
            smooth = ik.spheres.kind[k] != 2
            assert np.all(ok[smooth]), (j, np.abs(fd - g[:, j])[smooth].max())
            assert ok.mean() > 0.97
            checked += len(k)
    assert checked > 1000


def test_the_collision_term_keeps_the_ik_out_of_the_body(model, real_data):
    """Per-frame IK of dataset clips whose raw IK goes into the body: with the collision term, at most a quarter
    as many frames fail coal's check (it is a penalty, and the per-frame IK takes at most 8 steps a frame; the
    smoothing and the mesh check of baxter_sim.frames do the rest), while the bones are followed nearly as well."""
    from t2a_model.data import load_dataset

    robot, col, ik, *_ = model
    raw = BoneIK(robot)
    clips = {c.clip_id: c for c in load_dataset(real_data).clips}
    for cid in ("0003", "0994", "2302"):
        bones = human_bones(clips[cid].action)
        seed_r = seed_c = None
        inside = clear = 0
        cos_r, cos_c = [], []
        for b in bones:
            seed_r, seed_c = raw.solve(b, seed_r), ik.solve(b, seed_c)
            inside += col.in_collision(raw.full_q(seed_r))
            clear += not col.in_collision(ik.full_q(seed_c))
            cos_r.append((raw.link_directions(seed_r) * b).sum(-1).mean())
            cos_c.append((ik.link_directions(seed_c) * b).sum(-1).mean())
        assert inside >= 8, f"{cid}: the raw IK was expected in the body"
        assert len(bones) - clear <= inside / 4, f"{cid}: {len(bones) - clear} frames in collision with the term"
        assert np.mean(cos_c) > np.mean(cos_r) - 0.02


def contact_configurations(ik, col, n: int = 150, seed: int = 4) -> list[np.ndarray]:
    """Configurations on either side of a contact: a random configuration moved toward the IK's rest posture
    until it is just clear (bisection on coal's test at margin 0), a little before and after that point (not on it:
    there coal's own answer depends on its previous call, its GJK warm start), and farther before."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        q = rng.uniform(ik.lower, ik.upper)
        if not col.in_collision_exhaustive(ik.full_q(q), margin=0.0):
            continue
        good, bad = 0.0, 1.0  # fraction of the way from the posture (clear) to q (in contact)
        for _ in range(12):
            mid = 0.5 * (good + bad)
            good, bad = (mid, bad) if not col.in_collision_exhaustive(ik.full_q(ik.posture + mid * (q - ik.posture)),
                                                                      margin=0.0) else (good, mid)
        out += [ik.posture + s * (q - ik.posture) for s in (good - 0.002, min(bad + 0.002, 1.0), good - 0.02, 0.5 * good)]
    return out


def test_the_certificate_gives_coals_answers(model, real_data):
    """SelfCollision's certificate (the sphere model's lower bounds: baxter_sim.spheres.SphereModel.uncertain) never
    clears a pair that coal finds within the margin, and in_collision and the batch collisions() give the exhaustive
    test's answers, at margins 0, 1 and 2 cm, on random and dataset configurations and on both sides of contacts;
    where a joint other than the arms' is off neutral (the fingers), coal answers alone. And the certificate does
    clear most of the retargeter's checks (dataset frames), which is what it is for."""
    robot, col, ik, gm, gd, data = model
    rng = np.random.default_rng(3)
    qs = ([rng.uniform(ik.lower, ik.upper) for _ in range(150)] + dataset_configurations(ik, real_data, every=200)
          + contact_configurations(ik, col))
    spheres = col.spheres
    assert spheres is not None
    for q in qs:
        d_mesh = coal_distances(model, q)
        for margin in (0.0, 0.01, 0.02):
            named = set(spheres.uncertain(q, margin).tolist())
            within = set(np.flatnonzero(d_mesh <= margin).tolist())
            assert within <= named, f"pairs within {margin} m cleared: {[col.pair_names[k] for k in within - named]}"
    Q = np.array([ik.full_q(q) for q in qs])
    for margin in (0.0, 0.01, 0.02):
        truth = np.array([col.in_collision_exhaustive(x, margin) for x in Q])
        assert 20 < truth.sum() < len(Q) - 20
        assert np.array_equal([col.in_collision(x, margin) for x in Q], truth)
        assert np.array_equal(col.collisions(Q, margin), truth)
        first = col.collisions(Q, margin, first=True)
        k = int(np.argmax(truth))
        assert first[k] and not first[:k].any() and not first[k + 1:].any()
    # fingers open: the certificate does not apply (its finger spheres are at neutral); coal answers
    fingers = [robot.q_index(n) for n in robot.model.names[1:] if "finger" in n]
    assert fingers
    before = col.certified
    for x in Q[::7]:
        y = x.copy()
        y[fingers] = robot.model.upperPositionLimit[fingers]
        assert col.in_collision(y, 0.01) == col.in_collision_exhaustive(y, 0.01)
    assert col.certified == before
    frames = [ik.full_q(q) for q in dataset_configurations(ik, real_data, every=50)]
    clear = col.certified_clear(np.array(frames), 0.02)
    assert clear.mean() > 0.5, f"the certificate cleared only {clear.mean():.0%} of dataset frames at 2 cm"


def test_the_bounds_hold_between_grid_points_and_reach_past_every_sphere(model):
    """The grid of lower bounds (baxter_sim.spherefit.distance_bound), read between grid points as the certificate
    reads it (a sphere of radius 0 at random points near the torso and pedestal), is at most coal's exact distance
    to the mesh there and within the grid's spacing of it; and it is clamped beyond the largest arm sphere's radius
    plus the largest margin checked (2 cm), so that a far sphere is cleared."""
    import coal

    from baxter_sim.spherefit import BOUND_CLAMP, FIELD_SPACING, _point_distances
    from baxter_sim.certify import _bound_value

    robot, col, ik, *_ = model
    sm = col.spheres
    assert sm.sr.max() + 0.02 < BOUND_CLAMP
    objs = list(col.geom_model.geometryObjects)
    rng = np.random.default_rng(5)
    for f in range(len(sm.fh)):
        oi = next(o for o, (kind, idx) in sm.objects.items() if kind == "field" and idx == [f])
        g = robot.collision_model.geometryObjects[oi].geometry
        assert isinstance(g, coal.BVHModelOBBRSS)
        V = np.asarray(g.vertices())
        local = rng.uniform(V.min(0) - 0.2, V.max(0) + 0.2, size=(400, 3))
        exact = _point_distances(g, local)
        world = local @ sm.fR[f].T + sm.ft[f]
        bound = np.array([_bound_value(x, sm.fR, sm.ft, sm.forg, sm.fh, sm.fshape, sm.flow, sm.foff, sm.fgap, f, -1.0)
                          for x in world])
        assert np.all(bound <= exact + 1e-9), (bound - exact).max()
        near = exact < BOUND_CLAMP - 0.02
        assert near.sum() > 50
        assert np.all(bound[near] > exact[near] - np.sqrt(3) * FIELD_SPACING), objs[oi].name


def test_the_body_meshes_fields_are_shipped_and_read_from_the_package(model, tmp_path, monkeypatch):
    """Every body mesh the arms are checked against has its field in the package (a fresh install, CI
    included, reads it instead of building it for a minute), keyed by the mesh it was built from: the
    fields are those the tests above hold to coal's meshes."""
    from baxter_sim.spherefit import SHIPPED_FIELDS, bound_name, distance_bound, distance_field, field_name

    robot, col, ik, *_ = model
    objs = list(col.geom_model.geometryObjects)
    meshes = [objs[i].geometry for i in sorted({i for p in col.pairs for i in p}) if hasattr(objs[i].geometry, "num_tris")]
    assert meshes, "no body mesh among the checked pairs"
    monkeypatch.setenv("T2A_CACHE", str(tmp_path))  # an empty cache: only the package's copy can answer
    for g in meshes:
        assert (SHIPPED_FIELDS / field_name(g)).is_file(), f"no shipped field for a mesh of {g.num_tris} triangles"
        origin, spacing, values = distance_field(g)
        assert values.ndim == 3 and values.min() < 0 < values.max()
        assert (SHIPPED_FIELDS / bound_name(g)).is_file(), f"no shipped lower bounds for a mesh of {g.num_tris} triangles"
        lower, gap = distance_bound(g, origin, spacing, values.shape)
        assert lower.shape == values.shape and gap > 0.1
    assert not list(tmp_path.iterdir()), "a field or its bounds were built instead of read"
