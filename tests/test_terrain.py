"""Terrain geometry: analytic heights and slopes against MuJoCo's built models."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from gcmpc.diablo.terrain import (
    Bumpy,
    Flat,
    RampCourse,
    Slope,
    SlopedField,
    Terrain,
)

RAY_TOP = 30.0
# Planes and boxes are exact up to rounding; the plant's bump hfield is exact up to
# MuJoCo's float32 storage; the smooth field is a 5 cm sampling of a curved surface.
TOL_EXACT = 1e-6
TOL_BUMPS = 1e-5
TOL_FIELD = 5e-4


def build(terrain: Terrain, *, nominal: bool) -> tuple[mujoco.MjModel, mujoco.MjData]:
    """Terrain plus one free sphere, compiled."""
    spec = mujoco.MjSpec()
    terrain.add_to_spec(spec, nominal=nominal)
    body = spec.worldbody.add_body(name="ball", pos=[0.0, 0.0, RAY_TOP + 5.0])
    body.add_freejoint()
    body.add_geom(name="ball", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.05])
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return model, data


def ray_heights(model: mujoco.MjModel, data: mujoco.MjData, x, y) -> np.ndarray:
    """Ground height by casting rays straight down onto the static geoms."""
    ball = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "ball")
    geomid = np.zeros(1, np.int32)
    down = np.array([0.0, 0.0, -1.0])
    out = np.empty(len(x))
    for k, (xi, yi) in enumerate(zip(x, y, strict=True)):
        dist = mujoco.mj_ray(
            model, data, np.array([xi, yi, RAY_TOP]), down, None, 1, ball, geomid
        )
        assert geomid[0] >= 0, f"ray at ({xi}, {yi}) hit nothing"
        out[k] = RAY_TOP - dist
    return out


# (terrain, sampling box (xmin, xmax, ymin, ymax), tolerance for nominal / plant)
CASES = {
    "flat": (Flat(), (-8, 8, -8, 8), TOL_EXACT, TOL_EXACT),
    "slope+10": (Slope(10.0), (-8, 8, -8, 8), TOL_EXACT, TOL_EXACT),
    "slope-20": (Slope(-20.0), (-8, 8, -8, 8), TOL_EXACT, TOL_EXACT),
    "ramps": (RampCourse(), (-1, 15, -3, 3), TOL_EXACT, TOL_EXACT),
    "field": (SlopedField(), (-5, 5, -7, 3), TOL_FIELD, TOL_FIELD),
    "bumpy_flat": (Bumpy(Flat(), seed=1), (-13, 13, -13, 13), TOL_EXACT, TOL_BUMPS),
    "bumpy_slope": (
        Bumpy(Slope(15.0), seed=2),
        (-13, 13, -13, 13),
        TOL_EXACT,
        TOL_BUMPS,
    ),
    "bumpy_ramps": (Bumpy(RampCourse(), seed=3), (-2, 16, -3, 3), TOL_EXACT, TOL_BUMPS),
    "bumpy_field": (
        Bumpy(SlopedField(), extent=(-3, 3, -5, 1), seed=4),
        (-5, 5, -7, 3),
        TOL_FIELD,
        TOL_FIELD,
    ),
}


@pytest.mark.parametrize("nominal", [True, False])
@pytest.mark.parametrize("case", list(CASES))
def test_height_matches_mujoco_rays(case: str, nominal: bool) -> None:
    terrain, (x0, x1, y0, y1), tol_nominal, tol_plant = CASES[case]
    model, data = build(terrain, nominal=nominal)
    rng = np.random.default_rng(0)
    x = rng.uniform(x0, x1, 400)
    y = rng.uniform(y0, y1, 400)
    h = terrain.height(x, y, nominal=nominal)
    assert h.shape == (400,)
    err = np.abs(ray_heights(model, data, x, y) - h)
    assert err.max() < (tol_nominal if nominal else tol_plant), err.max()


@pytest.mark.parametrize("case", list(CASES))
def test_geoms_named_colliding_and_textured(case: str) -> None:
    terrain = CASES[case][0]
    for nominal in (True, False):
        model, _ = build(terrain, nominal=nominal)
        for g in range(model.ngeom):
            name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g)
            if model.geom_bodyid[g] != 0:
                assert name == "ball"
                continue
            assert name.startswith("terrain_")
            assert model.geom_contype[g] == 1 and model.geom_conaffinity[g] == 1
            assert model.geom_friction[g][0] == pytest.approx(1.0)
            assert model.geom_matid[g] >= 0
        has_bumps = isinstance(terrain, Bumpy) and not nominal
        names = [
            mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g)
            for g in range(model.ngeom)
        ]
        assert ("terrain_bumps" in names) == has_bumps


def test_height_broadcasts() -> None:
    terrain = SlopedField()
    h = terrain.height(np.zeros((3, 1)), np.zeros((1, 4)))
    assert h.shape == (3, 4)
    assert terrain.slope_ahead(0.0, 0.0, np.zeros(5)).shape == (5,)
    # arrays of one shape (the MPC's queries, which skip the broadcast) give the
    # numbers their broadcast does, and stay the caller's, unchanged
    x, y = np.linspace(-3, 3, 6), np.linspace(-5, 1, 6)
    yaw = np.full(6, 0.7)
    before = (x.copy(), y.copy(), yaw.copy())
    np.testing.assert_array_equal(
        terrain.slope_ahead(x, y, yaw),
        terrain.slope_ahead(x, y[:, None], 0.7).diagonal(),
    )
    for a, b in zip((x, y, yaw), before, strict=True):
        np.testing.assert_array_equal(a, b)
    assert float(Slope(10.0).height(1.0, 0.0)) == pytest.approx(
        math.tan(math.radians(10))
    )


@pytest.mark.parametrize("n", [2, 36, 500])  # the few-point and the NumPy check
def test_sloped_field_in_its_core_is_the_windowed_field(n: int) -> None:
    """Where the window is 1 the field skips it: the same numbers as through the
    window, for points all inside the core and for a batch with one outside."""
    field = SlopedField()
    rng = np.random.default_rng(n)
    x, y = rng.uniform(-2.4, 2.4, n), rng.uniform(-4.4, 0.4, n)
    for xs, ys in ((x, y), (np.append(x, 3.5), np.append(y, 0.0))):
        core, dcx, dcy, wx, dwx, wy, dwy = field._parts(xs, ys)
        w = wx * wy
        want = (w * core, dwx * wy * core + w * dcx, wx * dwy * core + w * dcy)
        got = field.height_gradient(xs, ys)
        for g, e in zip(got, want, strict=True):
            np.testing.assert_array_equal(g, e)
        np.testing.assert_array_equal(field.height(xs, ys), want[0])
        for g, e in zip(field.gradient(xs, ys), want[1:], strict=True):
            np.testing.assert_array_equal(g, e)
    assert field._in_core(x, y) and not field._in_core(np.append(x, 3.5), y)


def test_slope_ahead_on_a_slope() -> None:
    s = Slope(10.0)
    yaw = np.array([0.0, np.pi, np.pi / 2, -np.pi / 2])
    got = np.degrees(s.slope_ahead(np.ones(4), np.zeros(4), yaw))
    np.testing.assert_allclose(got, [10.0, -10.0, 0.0, 0.0], atol=1e-12)
    # Heading 60 deg off the fall line: atan(tan(10 deg) cos(60 deg)).
    want = math.atan(math.tan(math.radians(10)) * 0.5)
    assert float(s.slope_ahead(3.0, -2.0, math.radians(60))) == pytest.approx(want)


@pytest.mark.parametrize(
    "terrain",
    [Flat(), Slope(-17.0), RampCourse(), SlopedField(), Bumpy(Slope(12.0))],
    ids=["flat", "slope", "ramps", "field", "bumpy"],
)
def test_slope_ahead_matches_finite_differences(terrain: Terrain) -> None:
    rng = np.random.default_rng(1)
    n = 2000
    x = rng.uniform(-6, 15, n)
    y = rng.uniform(-7, 3, n)
    yaw = rng.uniform(-np.pi, np.pi, n)
    if isinstance(terrain, RampCourse):
        # Keep away from the kinks and the course's sides, where h is not smooth.
        kinks = np.array(list(terrain.segment_starts.values()))
        far = np.min(np.abs(x[:, None] - kinks[None, :]), axis=1) > 1e-3
        far &= np.abs(np.abs(y) - 0.5 * terrain.width) > 1e-3
        x, y, yaw = x[far], y[far], yaw[far]
    eps = 1e-5
    dx, dy = eps * np.cos(yaw), eps * np.sin(yaw)
    dh = terrain.height(x + dx, y + dy) - terrain.height(x - dx, y - dy)
    fd = np.arctan(dh / (2 * eps))
    np.testing.assert_allclose(terrain.slope_ahead(x, y, yaw), fd, atol=1e-6)


def test_ramp_course_layout() -> None:
    c = RampCourse()
    assert c.segment_starts == {
        "flat_before": 0.0,
        "ramp_up": 3.0,
        "plateau": 5.0,
        "ramp_down": 7.0,
        "flat_after": 9.0,
    }
    assert c.course_length == pytest.approx(14.0)
    rise = 2.0 * math.tan(math.radians(15.0))
    assert c.rise == pytest.approx(rise)
    np.testing.assert_allclose(
        c.height([1.0, 4.0, 6.0, 8.0, 12.0], 0.0), [0, rise / 2, rise, rise / 2, 0]
    )
    assert float(c.height(6.0, 2.5)) == 0.0  # beside the course
    up = math.radians(15.0)
    np.testing.assert_allclose(
        c.slope_ahead([1.0, 4.0, 6.0, 8.0], 0.0, 0.0), [0, up, 0, -up], atol=1e-12
    )


@pytest.mark.parametrize("course", [RampCourse(), RampCourse(alpha_deg=30, plateau=0)])
def test_ramp_course_transitions_have_no_steps(course: RampCourse) -> None:
    model, data = build(course, nominal=False)
    kinks = np.array(list(course.segment_starts.values())[1:])
    offsets = np.array([-1e-2, -1e-3, -1e-4, 0.0, 1e-4, 1e-3, 1e-2])
    x = (kinks[:, None] + offsets[None, :]).ravel()
    for y in (0.0, 0.5 * course.width - 0.01, -0.5 * course.width + 0.01):
        yy = np.full_like(x, y)
        err = np.abs(ray_heights(model, data, x, yy) - course.height(x, yy))
        assert err.max() < 1e-9, (y, err.max())
    # A dense scan along the centre line: no jump larger than the ramp itself makes.
    dx = 1e-3
    xs = np.arange(-0.5, course.course_length + 0.5, dx)
    h = ray_heights(model, data, xs, np.zeros_like(xs))
    assert np.abs(np.diff(h)).max() <= math.tan(course.alpha) * dx + 1e-9


def test_sloped_field_along_the_lemniscate() -> None:
    field = SlopedField()
    t = np.linspace(0.0, 1.0, 4001)
    x = 2.0 * np.sin(4 * np.pi * t)
    y = 2.0 * np.cos(2 * np.pi * t) - 2.0
    yaw = np.arctan2(np.gradient(y), np.gradient(x))
    slope = np.degrees(np.abs(field.slope_ahead(x, y, yaw)))
    assert 8.0 < slope.max() < 15.0
    assert float(field.height(0.0, 0.0)) == 0.0
    h = field.height(x, y)
    assert h.max() - h.min() > 0.2
    # The field fades into the z = 0 plane at its border.
    x0, x1, y0, y1 = field.extent
    border = np.linspace(0, 1, 50)
    assert np.all(field.height(x0 + (x1 - x0) * border, y0) == 0.0)
    assert np.all(field.height(x1, y0 + (y1 - y0) * border) == 0.0)


def test_bumpy_nominal_is_the_base() -> None:
    base = Slope(12.0)
    bumpy = Bumpy(base, seed=5)
    m_base, _ = build(base, nominal=True)
    m_nom, _ = build(bumpy, nominal=True)
    assert m_nom.nhfield == 0 and m_nom.ngeom == m_base.ngeom
    np.testing.assert_array_equal(m_nom.geom_pos, m_base.geom_pos)
    np.testing.assert_array_equal(m_nom.geom_quat, m_base.geom_quat)
    rng = np.random.default_rng(2)
    x, y = rng.uniform(-10, 10, (2, 500))
    np.testing.assert_array_equal(bumpy.height(x, y), base.height(x, y))
    np.testing.assert_array_equal(bumpy.slope_ahead(x, y, x), base.slope_ahead(x, y, x))


def test_bumps_are_on_top_and_bounded() -> None:
    bumpy = Bumpy(Slope(-8.0), max_height=0.05, seed=6)
    rng = np.random.default_rng(3)
    x, y = rng.uniform(-11.9, 11.9, (2, 5000))
    bump = bumpy.height(x, y, nominal=False) - bumpy.height(x, y)
    assert bump.min() >= -1e-12 and bump.max() <= 0.05 + 1e-12
    assert np.mean(bump > 1e-3) > 0.9
    th = bumpy.tile_heights
    assert th.shape == (96, 96)
    assert 0.0 <= th.min() and th.max() <= 0.05 and th.max() > 0.045
    # Tile tops are flat: away from tile edges the bump is the tile's height.
    cx = (np.floor(x / 0.25) + 0.5) * 0.25
    cy = (np.floor(y / 0.25) + 0.5) * 0.25
    np.testing.assert_allclose(
        bumpy.height(cx, cy, nominal=False) - bumpy.height(cx, cy),
        bumpy.bump(cx, cy),
        atol=1e-9,
    )
    np.testing.assert_array_equal(
        bumpy.plant_height(x, y), bumpy.height(x, y, nominal=False)
    )
    # Outside the extent: the base terrain.
    assert float(bumpy.height(20.0, 0.0, nominal=False)) == float(
        bumpy.height(20.0, 0.0)
    )


def test_bumpy_is_deterministic_per_seed() -> None:
    a1, a2, b = (Bumpy(Flat(), seed=s) for s in (7, 7, 8))
    np.testing.assert_array_equal(a1.tile_heights, a2.tile_heights)
    assert not np.array_equal(a1.tile_heights, b.tile_heights)
    m1, _ = build(a1, nominal=False)
    m2, _ = build(a2, nominal=False)
    m3, _ = build(b, nominal=False)
    np.testing.assert_array_equal(m1.hfield_data, m2.hfield_data)
    np.testing.assert_array_equal(m1.hfield_size, m2.hfield_size)
    assert not np.array_equal(m1.hfield_data, m3.hfield_data)
    assert a1 == a2 and a1 != b


def test_bumpy_ramp_course_default_extent() -> None:
    b = Bumpy(RampCourse(width=3.0))
    assert b.extent == (-1.0, 15.0, -1.5, 1.5)
    b = Bumpy(Flat(), extent=(-1.1, 2.05, -0.3, 0.3), tile=0.25)
    assert b.extent == (-1.25, 2.25, -0.5, 0.5)


@pytest.mark.parametrize(
    ("build_it", "message"),
    [
        (lambda: Slope(45.0), "< 45"),
        (lambda: Slope(-60.0), "< 45"),
        (lambda: Slope(float("nan")), "finite"),
        (lambda: Slope("steep"), "number"),
        (lambda: RampCourse(alpha_deg=0.0), "0 < alpha_deg"),
        (lambda: RampCourse(alpha_deg=-10.0), "0 < alpha_deg"),
        (lambda: RampCourse(ramp_length=-1.0), "ramp_length"),
        (lambda: RampCourse(flat_before=-0.5), "flat_before"),
        (lambda: RampCourse(width=0.0), "width"),
        (lambda: SlopedField(cell=0.0), "cell"),
        (lambda: SlopedField(core=(1, 0, 0, 1)), "xmin < xmax"),
        (lambda: SlopedField(cell=1e-3), "too large"),
        (lambda: Bumpy(Bumpy(Flat())), "non-bumpy"),
        (lambda: Bumpy(Flat(), seed=-1), "seed"),
        (lambda: Bumpy(Flat(), seed=1.5), "seed"),
        (lambda: Bumpy(Flat(), max_height=-0.01), "max_height"),
        (lambda: Bumpy(Flat(), tile=0.1, cell=0.2), "must not exceed"),
    ],
)
def test_bad_parameters_raise(build_it, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        build_it()


def test_one_terrain_per_spec() -> None:
    spec = mujoco.MjSpec()
    Flat().add_to_spec(spec, nominal=True)
    with pytest.raises(ValueError, match="one terrain per spec"):
        Slope(5.0).add_to_spec(spec, nominal=True)


def test_wheel_sized_sphere_rests_on_the_plant_ground() -> None:
    bumpy = Bumpy(Flat(), seed=9)
    spec = mujoco.MjSpec()
    spec.option.timestep = 0.002
    bumpy.add_to_spec(spec, nominal=False)
    x, y, r = 1.125, -0.375, 0.0935  # a tile centre
    start = float(bumpy.height(x, y, nominal=False)) + r + 0.01
    body = spec.worldbody.add_body(name="wheel", pos=[x, y, start])
    body.add_freejoint()
    body.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[r], mass=1.4)
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_step(model, data, nstep=250)
    rest = float(bumpy.height(x, y, nominal=False)) + r
    assert data.qpos[2] == pytest.approx(rest, abs=2e-3)
    assert data.ncon > 0


@pytest.mark.parametrize("heading", [0.0, 90.0, 45.0, -120.0])
def test_a_slope_rises_along_its_heading(heading: float) -> None:
    import mujoco

    from gcmpc.diablo.model import load_surrogate

    t = Slope(15.0, heading_deg=heading)
    h = np.radians(heading)
    # the analytic slope along the heading is alpha, across it zero
    np.testing.assert_allclose(t.slope_ahead(0.3, -0.2, h), np.radians(15.0))
    np.testing.assert_allclose(t.slope_ahead(0.3, -0.2, h + np.pi / 2), 0.0, atol=1e-12)
    # and the MuJoCo plane has the analytic normal
    m = load_surrogate(t)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    n = d.geom_xmat[m.geom("terrain_ground").id].reshape(3, 3)[:, 2]
    gx, gy = t.gradient(np.array([1.0]), np.array([2.0]))
    want = np.array([-gx[0], -gy[0], 1.0])
    np.testing.assert_allclose(n, want / np.linalg.norm(want), atol=1e-9)


@pytest.mark.parametrize(
    "terrain",
    [Flat(), Slope(-17.0), RampCourse(), SlopedField(), Bumpy(Slope(12.0))],
    ids=["flat", "slope", "ramps", "field", "bumpy"],
)
def test_height_and_gradient_at_once_are_each_alone(terrain: Terrain) -> None:
    rng = np.random.default_rng(2)
    x, y = rng.uniform(-6, 15, 200), rng.uniform(-7, 3, 200)
    h, gx, gy = terrain.height_gradient(x, y)
    np.testing.assert_array_equal(h, terrain.height(x, y))
    np.testing.assert_array_equal(np.stack([gx, gy]), terrain.gradient(x, y))


def test_the_field_point_by_point_is_the_field_in_a_batch() -> None:
    # a batch within the core takes the window's flat top without computing it;
    # one with points in the fall-off computes the window everywhere: the same
    # numbers either way
    field = SlopedField()
    rng = np.random.default_rng(3)
    x, y = rng.uniform(-4.0, 4.0, 300), rng.uniform(-6.0, 2.0, 300)
    x0, x1, y0, y1 = field.core
    inside = (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)
    assert 50 < inside.sum() < 250  # both kinds of points
    batch = np.stack(field.height_gradient(x, y))
    alone = np.stack(
        [
            np.array(field.height_gradient(x[i : i + 1], y[i : i + 1]))[:, 0]
            for i in range(300)
        ],
        axis=1,
    )
    np.testing.assert_array_equal(alone, batch)
