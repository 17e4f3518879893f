"""Terrains: ground geometry for MuJoCo models with an analytic height function.

Every terrain is a frozen dataclass that knows

- ``height(x, y, *, nominal=True)``: ground height in metres, vectorised;
- ``slope_ahead(x, y, yaw)``: slope angle (rad) of the nominal ground along the
  heading ``[cos yaw, sin yaw]``, positive uphill, ``atan(grad h . heading)``; the
  upper layer turns it into the ``alpha`` goal;
- ``add_to_spec(spec, *, nominal)``: adds the ground to ``spec.worldbody``;
  ``nominal=True`` is the MPC's internal model (smooth), ``nominal=False`` the
  simulated plant (with bumps where the terrain has them);
- ``to_dict()``, inverted by :func:`terrain_from_dict`, for configs and checkpoints.

Kinds: :class:`Flat`, :class:`Slope`, :class:`RampCourse`, :class:`SlopedField` and
:class:`Bumpy` (domain randomisation on top of any of the others).
:func:`make_terrain` builds one by its CLI name.

Conventions shared by all terrains:

- Geom, texture and material names start with ``"terrain_"``.
- Collision bits: every terrain geom has ``contype=1, conaffinity=1``. Robot models
  give their wheels matching bits and switch the other collisions off. Terrain
  geoms all belong to the world body, so they never collide with one another.
- Friction ``(1.0, 0.005, 0.0001)`` (sliding, torsional, rolling).
- Only :class:`Bumpy` differs between ``nominal=True`` and ``nominal=False``;
  ``height(..., nominal=False)`` (alias ``plant_height(x, y)``) gives the plant's
  ground (bumps included), which is what spawning the robot needs.
  ``slope_ahead`` always describes the nominal ground.
"""

from __future__ import annotations

import abc
import math
import operator
from dataclasses import KW_ONLY, dataclass
from functools import cached_property
from typing import Any, ClassVar

import mujoco
import numpy as np
from numpy.typing import ArrayLike, NDArray

from gcmpc.checks import nonnegative, positive, real

PREFIX = "terrain_"
CONTYPE = 1
CONAFFINITY = 1
FRICTION = (1.0, 0.005, 0.0001)
MAX_ABS_SLOPE_DEG = 45.0
"""Slopes must be strictly below this (|alpha| < 45 deg)."""

_PLANE_HALF_SIZE = 50.0  # 100 m x 100 m ground plane
_HFIELD_DEPTH = 0.1  # hfield solid thickness below its lowest point, m
_MAX_HFIELD_POINTS = 4_000_000

FloatArray = NDArray[np.float64]


# ----------------------------------------------------------------------------------
# Validation helpers


def _slope_deg(name: str, value: Any) -> float:
    v = real(name, value)
    if abs(v) >= MAX_ABS_SLOPE_DEG:
        raise ValueError(
            f"{name} must satisfy |{name}| < {MAX_ABS_SLOPE_DEG:g} deg, got {v} deg."
        )
    return v


def _box(name: str, value: Any) -> tuple[float, float, float, float]:
    try:
        vals = tuple(value)
    except TypeError:
        raise ValueError(
            f"{name} must be (xmin, xmax, ymin, ymax), got {value!r}."
        ) from None
    if len(vals) != 4:
        raise ValueError(f"{name} must be (xmin, xmax, ymin, ymax), got {value!r}.")
    x0, x1, y0, y1 = (real(name, v) for v in vals)
    if not (x0 < x1 and y0 < y1):
        raise ValueError(
            f"{name} must be (xmin, xmax, ymin, ymax) with xmin < xmax and "
            f"ymin < ymax, got {value!r}."
        )
    return (x0, x1, y0, y1)


def _set(obj: Any, name: str, value: Any) -> None:
    object.__setattr__(obj, name, value)


def _broadcast(*values: ArrayLike) -> list[FloatArray]:
    """``values`` as float arrays of their broadcast shape (arrays of one shape
    as they are: the MPC's queries, for which ``np.broadcast_arrays`` cost more
    than the terrain's arithmetic)."""
    arrays = [np.asarray(v, float) for v in values]
    shape = arrays[0].shape
    if all(a.shape == shape for a in arrays):
        return arrays
    return np.broadcast_arrays(*arrays)


def _xy(x: ArrayLike, y: ArrayLike) -> tuple[FloatArray, FloatArray]:
    xa, ya = _broadcast(x, y)
    return xa, ya


# ----------------------------------------------------------------------------------
# MjSpec helpers


def _quat_y(angle: float) -> list[float]:
    """Quaternion (w, x, y, z) of a rotation by ``angle`` about the world y axis."""
    return [math.cos(angle / 2), 0.0, math.sin(angle / 2), 0.0]


def _ensure_assets(spec: mujoco.MjSpec) -> None:
    """Add the shared terrain textures and materials once per spec."""
    if spec.texture(PREFIX + "checker") is None:
        spec.add_texture(
            name=PREFIX + "checker",
            type=mujoco.mjtTexture.mjTEXTURE_2D,
            builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
            width=256,
            height=256,
            rgb1=[0.32, 0.36, 0.40],
            rgb2=[0.22, 0.26, 0.30],
            mark=mujoco.mjtMark.mjMARK_EDGE,
            markrgb=[0.75, 0.75, 0.75],
        )
    role = mujoco.mjtTextureRole.mjTEXROLE_RGB
    # One checker period (two 0.5 m squares) per metre on planes.
    for mat_name, rgba, textured in (
        ("ground", [1.0, 1.0, 1.0, 1.0], True),
        ("ramp", [0.55, 0.45, 0.35, 1.0], False),
        ("field", [0.45, 0.55, 0.40, 1.0], False),
        ("bumps", [0.60, 0.55, 0.45, 1.0], False),
    ):
        if spec.material(PREFIX + mat_name) is None:
            mat = spec.add_material(
                name=PREFIX + mat_name,
                rgba=rgba,
                texrepeat=[1.0, 1.0],
                texuniform=True,
                reflectance=0.05,
            )
            if textured:
                mat.textures[role] = PREFIX + "checker"


def _add_geom(spec: mujoco.MjSpec, name: str, **kwargs: Any) -> mujoco.MjsGeom:
    if spec.geom(PREFIX + name) is not None:
        raise ValueError(
            f"spec already has a geom {PREFIX + name!r}: add one terrain per spec."
        )
    return spec.worldbody.add_geom(
        name=PREFIX + name,
        contype=CONTYPE,
        conaffinity=CONAFFINITY,
        friction=list(FRICTION),
        **kwargs,
    )


def _add_ground_plane(
    spec: mujoco.MjSpec, *, angle: float = 0.0, heading: float = 0.0
) -> None:
    """A 100 m x 100 m plane through the origin, tilted by ``angle`` about the
    horizontal axis at ``heading + 90 deg`` (about y for heading 0)."""
    c, s = math.cos(angle / 2), math.sin(angle / 2)
    quat = [c, -s * math.sin(heading), s * math.cos(heading), 0.0]
    _add_geom(
        spec,
        "ground",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[_PLANE_HALF_SIZE, _PLANE_HALF_SIZE, 0.05],
        quat=quat,
        material=PREFIX + "ground",
    )


@dataclass(frozen=True)
class _Grid:
    """Heights on a regular grid, the way a MuJoCo hfield stores them.

    ``z[r, c]`` is the height at ``(xs[c], ys[r])``; row 0 is the lowest y.
    """

    xs: FloatArray  # (ncol,)
    ys: FloatArray  # (nrow,)
    z: FloatArray  # (nrow, ncol)

    def interpolate(self, x: FloatArray, y: FloatArray) -> tuple[FloatArray, NDArray]:
        """MuJoCo's hfield surface at (x, y) and a mask of points inside the grid.

        MuJoCo splits each cell along the diagonal from (r, c) to (r + 1, c + 1);
        within a cell with local coordinates (u, v) in [0, 1]^2 (u along x) the
        surface is planar on each triangle.
        """
        xs, ys, z = self.xs, self.ys, self.z
        dx = (xs[-1] - xs[0]) / (len(xs) - 1)
        dy = (ys[-1] - ys[0]) / (len(ys) - 1)
        inside = (x >= xs[0]) & (x <= xs[-1]) & (y >= ys[0]) & (y <= ys[-1])
        u = (x - xs[0]) / dx
        v = (y - ys[0]) / dy
        c = np.clip(np.floor(u), 0, len(xs) - 2).astype(np.intp)
        r = np.clip(np.floor(v), 0, len(ys) - 2).astype(np.intp)
        fu = np.clip(u - c, 0.0, 1.0)
        fv = np.clip(v - r, 0.0, 1.0)
        z00, z01 = z[r, c], z[r, c + 1]
        z10, z11 = z[r + 1, c], z[r + 1, c + 1]
        lower = z00 + fu * (z01 - z00) + fv * (z11 - z01)
        upper = z00 + fu * (z11 - z10) + fv * (z10 - z00)
        return np.where(fu >= fv, lower, upper), inside

    def add_to_spec(self, spec: mujoco.MjSpec, name: str, material: str) -> None:
        zmin, zmax = float(self.z.min()), float(self.z.max())
        span = zmax - zmin
        # MuJoCo rescales user elevation data to [0, 1]; hand it over already there.
        data = (self.z - zmin) / span if span > 0 else np.zeros_like(self.z)
        rx = 0.5 * (self.xs[-1] - self.xs[0])
        ry = 0.5 * (self.ys[-1] - self.ys[0])
        spec.add_hfield(
            name=PREFIX + name,
            size=[rx, ry, max(span, 1e-6), _HFIELD_DEPTH],
            nrow=len(self.ys),
            ncol=len(self.xs),
            userdata=data.astype(np.float32).ravel().tolist(),
        )
        _add_geom(
            spec,
            name,
            type=mujoco.mjtGeom.mjGEOM_HFIELD,
            hfieldname=PREFIX + name,
            pos=[
                0.5 * (self.xs[0] + self.xs[-1]),
                0.5 * (self.ys[0] + self.ys[-1]),
                zmin,
            ],
            material=PREFIX + material,
        )


def _grid_axis(lo: float, hi: float, cell: float) -> FloatArray:
    n = max(int(round((hi - lo) / cell)) + 1, 2)
    return np.linspace(lo, hi, n)


def _check_grid_size(name: str, nx: int, ny: int) -> None:
    if nx * ny > _MAX_HFIELD_POINTS:
        raise ValueError(
            f"{name}: a {ny} x {nx} heightfield is too large; use a coarser cell "
            f"or a smaller extent (at most {_MAX_HFIELD_POINTS} points)."
        )


# ----------------------------------------------------------------------------------
# Terrains


class Terrain(abc.ABC):
    """Ground for the robot: analytic height and MuJoCo geometry."""

    kind: ClassVar[str]
    #: the nominal ground is a heightfield in MuJoCo (dear to simulate: several
    #: contacts per wheel), which an MPC may model more cheaply
    #: (:mod:`gcmpc.diablo.ground`); planes and boxes are cheap already
    heightfield: ClassVar[bool] = False

    def height(self, x: ArrayLike, y: ArrayLike, *, nominal: bool = True) -> FloatArray:
        """Ground height at (x, y).

        Args:
            x, y: positions (m), any broadcastable shapes.
            nominal: True for the MPC's smooth ground, False for the plant's ground
                (only :class:`Bumpy` differs).

        Returns:
            Heights (m) with the broadcast shape of x and y.
        """
        xa, ya = _xy(x, y)
        return self._height(xa, ya)

    def plant_height(self, x: ArrayLike, y: ArrayLike) -> FloatArray:
        """The simulated plant's ground height, ``height(x, y, nominal=False)``."""
        return self.height(x, y, nominal=False)

    def slope_ahead(self, x: ArrayLike, y: ArrayLike, yaw: ArrayLike) -> FloatArray:
        """Slope angle (rad) of the nominal ground along the heading, uphill > 0.

        ``atan(dh/dx cos(yaw) + dh/dy sin(yaw))``, broadcast over x, y and yaw.
        """
        xa, ya, yawa = _broadcast(x, y, yaw)
        gx, gy = self._gradient(xa, ya)
        return np.arctan(gx * np.cos(yawa) + gy * np.sin(yawa))

    def gradient(self, x: ArrayLike, y: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Analytic gradient (dh/dx, dh/dy) of the nominal height at (x, y)."""
        xa, ya = _xy(x, y)
        return self._gradient(xa, ya)

    def height_gradient(
        self, x: ArrayLike, y: ArrayLike
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """``height(x, y)`` and ``gradient(x, y)`` of the nominal ground at once
        (what the MPC's ground refresh asks every cycle; a terrain whose two share
        their work computes it once)."""
        xa, ya = _xy(x, y)
        return self._height_gradient(xa, ya)

    def _height_gradient(
        self, x: FloatArray, y: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        return (self._height(x, y), *self._gradient(x, y))

    @abc.abstractmethod
    def _height(self, x: FloatArray, y: FloatArray) -> FloatArray: ...

    @abc.abstractmethod
    def _gradient(
        self, x: FloatArray, y: FloatArray
    ) -> tuple[FloatArray, FloatArray]: ...

    @abc.abstractmethod
    def add_to_spec(self, spec: mujoco.MjSpec, *, nominal: bool) -> None:
        """Add the ground geoms (and assets) to ``spec.worldbody``.

        Args:
            spec: the model being built; it must not hold another terrain.
            nominal: True for the MPC's internal model, False for the plant.
        """


@dataclass(frozen=True)
class Flat(Terrain):
    """Level ground: a 100 m x 100 m plane at z = 0."""

    kind: ClassVar[str] = "flat"

    def _height(self, x: FloatArray, y: FloatArray) -> FloatArray:
        return np.zeros_like(x)

    def _gradient(self, x: FloatArray, y: FloatArray) -> tuple[FloatArray, FloatArray]:
        return np.zeros_like(x), np.zeros_like(x)

    def add_to_spec(self, spec: mujoco.MjSpec, *, nominal: bool) -> None:
        _ensure_assets(spec)
        _add_ground_plane(spec)


@dataclass(frozen=True)
class Slope(Terrain):
    """An inclined plane through the origin rising along the direction
    ``heading_deg`` (0: +x): h = (x cos h + y sin h) tan(alpha).

    Args:
        alpha_deg: inclination in degrees, |alpha_deg| < 45; negative goes downhill
            along the direction. Training draws it from (-25, 25).
        heading_deg: the direction of steepest ascent in the plane, degrees from +x.
    """

    alpha_deg: float = 0.0
    heading_deg: float = 0.0
    kind: ClassVar[str] = "slope"

    def __post_init__(self) -> None:
        _set(self, "alpha_deg", _slope_deg("alpha_deg", self.alpha_deg))
        _set(self, "heading_deg", real("heading_deg", self.heading_deg))

    @property
    def alpha(self) -> float:
        """Inclination in radians."""
        return math.radians(self.alpha_deg)

    @property
    def _direction(self) -> tuple[float, float]:
        h = math.radians(self.heading_deg)
        return math.cos(h), math.sin(h)

    def _height(self, x: FloatArray, y: FloatArray) -> FloatArray:
        cx, cy = self._direction
        return (x * cx + y * cy) * math.tan(self.alpha)

    def _gradient(self, x: FloatArray, y: FloatArray) -> tuple[FloatArray, FloatArray]:
        cx, cy = self._direction
        t = math.tan(self.alpha)
        return np.full_like(x, t * cx), np.full_like(x, t * cy)

    def add_to_spec(self, spec: mujoco.MjSpec, *, nominal: bool) -> None:
        _ensure_assets(spec)
        # A rotation by -alpha about the horizontal axis perpendicular to the
        # direction turns the normal z into (-sin a cos h, -sin a sin h, cos a).
        _add_ground_plane(
            spec, angle=-self.alpha, heading=math.radians(self.heading_deg)
        )


@dataclass(frozen=True)
class RampCourse(Terrain):
    """Flat, up a ramp, plateau, down a ramp, flat, along +x from x = 0.

    The course (paper E4/E5) is built from boxes on a z = 0 ground plane: one
    rotated box per ramp and one box for the plateau. Each ramp box's top edge
    meets the ground and the plateau top exactly, and its end faces lie below the
    neighbouring surfaces (true for alpha < 45 deg), so no step or gap is exposed.
    Beside the course (|y| > width / 2) and before x = 0 the ground is z = 0.

    Args:
        alpha_deg: ramp angle in degrees, 0 < alpha_deg < 45.
        flat_before: length (m) of level ground from x = 0 to the first ramp.
        ramp_length: horizontal length (m) of each ramp (> 0).
        plateau: length (m) of the level top (0 gives a ridge).
        flat_after: length (m) of level ground after the second ramp.
        width: width (m) of the ramps and plateau, centred on y = 0.
    """

    alpha_deg: float = 15.0
    flat_before: float = 3.0
    ramp_length: float = 2.0
    plateau: float = 2.0
    flat_after: float = 5.0
    width: float = 4.0
    kind: ClassVar[str] = "ramp_course"

    def __post_init__(self) -> None:
        a = _slope_deg("alpha_deg", self.alpha_deg)
        if a <= 0.0:
            raise ValueError(
                f"RampCourse needs 0 < alpha_deg < 45 (it climbs first), got {a}."
            )
        _set(self, "alpha_deg", a)
        _set(self, "flat_before", nonnegative("flat_before", self.flat_before))
        _set(self, "ramp_length", positive("ramp_length", self.ramp_length))
        _set(self, "plateau", nonnegative("plateau", self.plateau))
        _set(self, "flat_after", nonnegative("flat_after", self.flat_after))
        _set(self, "width", positive("width", self.width))

    @property
    def alpha(self) -> float:
        """Ramp angle in radians."""
        return math.radians(self.alpha_deg)

    @property
    def rise(self) -> float:
        """Plateau height (m)."""
        return self.ramp_length * math.tan(self.alpha)

    @property
    def segment_starts(self) -> dict[str, float]:
        """x (m) where each segment begins, in course order."""
        x1 = self.flat_before
        x2 = x1 + self.ramp_length
        x3 = x2 + self.plateau
        x4 = x3 + self.ramp_length
        return {
            "flat_before": 0.0,
            "ramp_up": x1,
            "plateau": x2,
            "ramp_down": x3,
            "flat_after": x4,
        }

    @property
    def course_length(self) -> float:
        """x (m) of the end of the last flat segment."""
        return self.segment_starts["flat_after"] + self.flat_after

    def _kinks(self) -> tuple[float, float, float, float]:
        s = self.segment_starts
        return s["ramp_up"], s["plateau"], s["ramp_down"], s["flat_after"]

    def _on_course(self, y: FloatArray) -> NDArray:
        return np.abs(y) <= 0.5 * self.width

    def _height(self, x: FloatArray, y: FloatArray) -> FloatArray:
        x1, x2, x3, x4 = self._kinks()
        h = np.interp(x, [x1, x2, x3, x4], [0.0, self.rise, self.rise, 0.0])
        return np.where(self._on_course(y), h, 0.0)

    def _gradient(self, x: FloatArray, y: FloatArray) -> tuple[FloatArray, FloatArray]:
        x1, x2, x3, x4 = self._kinks()
        t = math.tan(self.alpha)
        gx = np.where((x >= x1) & (x < x2), t, 0.0)
        gx = np.where((x >= x3) & (x < x4), -t, gx)
        return np.where(self._on_course(y), gx, 0.0), np.zeros_like(x)

    def add_to_spec(self, spec: mujoco.MjSpec, *, nominal: bool) -> None:
        _ensure_assets(spec)
        _add_ground_plane(spec)
        a, H, hw = self.alpha, self.rise, 0.5 * self.width
        x1, x2, x3, x4 = self._kinks()
        half_len = 0.5 * self.ramp_length / math.cos(a)
        # Thick enough that the bottom face stays below z = 0 under the whole top.
        half_thick = 0.5 * H * math.cos(a) + 0.05
        for name, x_lo, angle, normal_x in (
            ("ramp_up", x1, -a, -math.sin(a)),
            ("ramp_down", x3, a, math.sin(a)),
        ):
            top_centre = np.array([x_lo + 0.5 * self.ramp_length, 0.0, 0.5 * H])
            normal = np.array([normal_x, 0.0, math.cos(a)])
            _add_geom(
                spec,
                name,
                type=mujoco.mjtGeom.mjGEOM_BOX,
                size=[half_len, hw, half_thick],
                pos=(top_centre - half_thick * normal).tolist(),
                quat=_quat_y(angle),
                material=PREFIX + "ramp",
            )
        if self.plateau > 0.0:
            half_h = 0.5 * H + 0.05
            _add_geom(
                spec,
                "plateau",
                type=mujoco.mjtGeom.mjGEOM_BOX,
                size=[0.5 * self.plateau, hw, half_h],
                pos=[0.5 * (x2 + x3), 0.0, H - half_h],
                material=PREFIX + "ramp",
            )


def _within(s: FloatArray, lo: float, hi: float) -> bool:
    """Whether every entry of ``s`` lies in [lo, hi] (True for none)."""
    if s.size <= 64:  # the MPC's few points: Python's min and max cost less
        v = s.ravel().tolist()
        return min(v, default=lo) >= lo and max(v, default=hi) <= hi
    return bool(s.min(initial=lo) >= lo and s.max(initial=hi) <= hi)


def _taper(
    s: FloatArray, lo: float, hi: float, margin: float
) -> tuple[FloatArray, FloatArray]:
    """Window equal to 1 on [lo, hi], falling to 0 over ``margin`` each side (C1).

    Returns the window and its derivative with respect to s.
    """
    if _within(s, lo, hi):  # all on the flat top
        return np.ones_like(s), np.zeros_like(s)
    # Distance outside [lo, hi], as a fraction of the margin, clipped to [0, 1].
    below = (lo - s) / margin
    above = (s - hi) / margin
    d = np.clip(np.maximum(below, above), 0.0, 1.0)
    w = 0.5 * (1.0 + np.cos(np.pi * d))
    dd_ds = np.where(
        (d > 0.0) & (d < 1.0), np.where(below > above, -1.0, 1.0) / margin, 0.0
    )
    dw = -0.5 * np.pi * np.sin(np.pi * d) * dd_ds
    return w, dw


@dataclass(frozen=True)
class SlopedField(Terrain):
    """Smooth rolling ground for the lemniscate experiment (paper: sloped surface).

    Height ``h = w(x, y) * (ax (1 - cos(kx x)) + ay (1 - cos(ky y))) / 2`` with
    ``kx = 2 pi / wavelength_x`` and ``ky = 2 pi / wavelength_y``: two cosine
    undulations (zero at the origin, where the figure eight starts, non-negative
    everywhere) times a window ``w`` that is 1 on ``core`` and falls smoothly (C1)
    to 0 over ``margin`` around it, so the field blends into the z = 0 plane.
    With the defaults the lemniscate ``x = 2 sin(4 pi t / T)``,
    ``y = 2 cos(2 pi t / T) - 2`` (x in [-2, 2], y in [-4, 0]) climbs 0.25 m from
    the start to the crossing at (0, -2) and spans heights 0 to 0.37 m; slopes
    along the path reach 11.2 deg, 15.5 deg anywhere in the core and about 21 deg
    in the fall-off, which the path never enters.

    MuJoCo sees a heightfield sampled from the same function with spacing
    ``cell`` over the core plus margin, on top of a z = 0 ground plane; at 5 cm it
    matches the analytic height within 0.5 mm.

    Args:
        amplitude_x, amplitude_y: peak-to-peak heights (m) of the undulations.
        wavelength_x, wavelength_y: their wavelengths (m).
        core: (xmin, xmax, ymin, ymax) region where the window is 1.
        margin: width (m) of the smooth fall-off around the core.
        cell: heightfield grid spacing (m).
    """

    amplitude_x: float = 0.25
    amplitude_y: float = 0.25
    wavelength_x: float = 4.0
    wavelength_y: float = 4.0
    core: tuple[float, float, float, float] = (-2.5, 2.5, -4.5, 0.5)
    margin: float = 2.0
    cell: float = 0.05
    kind: ClassVar[str] = "sloped_field"
    heightfield: ClassVar[bool] = True

    def __post_init__(self) -> None:
        _set(self, "amplitude_x", nonnegative("amplitude_x", self.amplitude_x))
        _set(self, "amplitude_y", nonnegative("amplitude_y", self.amplitude_y))
        _set(self, "wavelength_x", positive("wavelength_x", self.wavelength_x))
        _set(self, "wavelength_y", positive("wavelength_y", self.wavelength_y))
        _set(self, "core", _box("core", self.core))
        _set(self, "margin", positive("margin", self.margin))
        cell = positive("cell", self.cell)
        if cell > 0.5:
            raise ValueError(f"cell must be at most 0.5 m, got {cell}.")
        _set(self, "cell", cell)
        x0, x1, y0, y1 = self.extent
        _check_grid_size(
            "SlopedField", round((x1 - x0) / cell) + 1, round((y1 - y0) / cell) + 1
        )

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(xmin, xmax, ymin, ymax) outside of which the height is 0."""
        x0, x1, y0, y1 = self.core
        m = self.margin
        return (x0 - m, x1 + m, y0 - m, y1 + m)

    @cached_property
    def _wavenumbers(self) -> tuple[float, float]:
        return 2 * np.pi / self.wavelength_x, 2 * np.pi / self.wavelength_y

    def _core_height(self, x: FloatArray, y: FloatArray) -> FloatArray:
        kx, ky = self._wavenumbers
        return 0.5 * self.amplitude_x * (
            1 - np.cos(kx * x)
        ) + 0.5 * self.amplitude_y * (1 - np.cos(ky * y))

    def _core_gradient(self, x: FloatArray, y: FloatArray) -> tuple[FloatArray, ...]:
        kx, ky = self._wavenumbers
        dcore_dx = 0.5 * self.amplitude_x * kx * np.sin(kx * x)
        dcore_dy = 0.5 * self.amplitude_y * ky * np.sin(ky * y)
        return dcore_dx, dcore_dy

    def _in_core(self, x: FloatArray, y: FloatArray) -> bool:
        """Whether every point lies where the window is 1 (the MPC's queries
        along the lemniscate do): there the height and its gradient are the
        core's alone, the same numbers for a third of the work."""
        x0, x1, y0, y1 = self.core
        return _within(x, x0, x1) and _within(y, y0, y1)

    def _parts(self, x: FloatArray, y: FloatArray) -> tuple[FloatArray, ...]:
        """Core height, its x and y derivatives, and the x and y windows with theirs."""
        x0, x1, y0, y1 = self.core
        wx, dwx = _taper(x, x0, x1, self.margin)
        wy, dwy = _taper(y, y0, y1, self.margin)
        return self._core_height(x, y), *self._core_gradient(x, y), wx, dwx, wy, dwy

    def _height(self, x: FloatArray, y: FloatArray) -> FloatArray:
        if self._in_core(x, y):
            return self._core_height(x, y)
        core, _, _, wx, _, wy, _ = self._parts(x, y)
        return wx * wy * core

    def _gradient(self, x: FloatArray, y: FloatArray) -> tuple[FloatArray, FloatArray]:
        if self._in_core(x, y):
            return self._core_gradient(x, y)
        return self._windowed(x, y)[1:]

    def _height_gradient(
        self, x: FloatArray, y: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        if self._in_core(x, y):
            return self._core_height(x, y), *self._core_gradient(x, y)
        return self._windowed(x, y)

    def _windowed(
        self, x: FloatArray, y: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Height and gradient through the window, anywhere (the core test done)."""
        core, dcx, dcy, wx, dwx, wy, dwy = self._parts(x, y)
        w = wx * wy
        return w * core, dwx * wy * core + w * dcx, wx * dwy * core + w * dcy

    @cached_property
    def _grid(self) -> _Grid:
        x0, x1, y0, y1 = self.extent
        xs = _grid_axis(x0, x1, self.cell)
        ys = _grid_axis(y0, y1, self.cell)
        return _Grid(xs, ys, self._height(*np.meshgrid(xs, ys)))

    def add_to_spec(self, spec: mujoco.MjSpec, *, nominal: bool) -> None:
        _ensure_assets(spec)
        _add_ground_plane(spec)
        self._grid.add_to_spec(spec, "field", "field")


@dataclass(frozen=True)
class Bumpy(Terrain):
    """Domain randomisation: random square tiles raised on top of a base terrain.

    ``nominal=True`` is the base terrain unchanged. ``nominal=False`` adds, over
    ``extent``, a heightfield whose surface is the base height plus one height per
    ``tile`` x ``tile`` square, drawn from U(0, max_height) (paper: bumpy floor,
    each placement z ~ U(0, 0.05) m). Tiles are aligned to multiples of ``tile``
    from the origin. The heightfield samples the tile heights at cell centres
    (spacing ``cell``), so each tile has a flat top and its edges become short
    ramps one cell wide (a 5 cm rise over 5 cm at the defaults). One hfield geom
    was chosen over one box per tile: for a 0.0935 m sphere rolling on a 24 m x
    24 m field (mj_step, 1 ms, one CPU core) the hfield costs 24 us a step against
    220 us for 9216 boxes (a bare plane: 7 us), and builds in about 50 ms.
    The base geoms stay underneath and take over outside the extent.

    ``height(x, y, nominal=False)`` is exactly MuJoCo's plant ground: the larger
    of the base height and the heightfield's triangulated surface. The same
    arguments (seed included) give the same terrain, bit for bit.

    Args:
        base: the terrain to roughen (any kind but Bumpy).
        tile: tile edge length (m).
        max_height: tiles are U(0, max_height) high (m).
        extent: (xmin, xmax, ymin, ymax) covered by tiles; rounded outwards to
            whole tiles. Default: 24 m x 24 m around the origin; for a RampCourse
            the course from x = -1 to its end + 1 and its width.
        seed: seed of the tile heights (numpy default_rng).
        cell: heightfield grid spacing (m), at most ``tile``; a divisor of
            ``tile`` keeps tile tops flat.
    """

    base: Terrain
    _: KW_ONLY
    tile: float = 0.25
    max_height: float = 0.05
    extent: tuple[float, float, float, float] | None = None
    seed: int = 0
    cell: float = 0.05
    kind: ClassVar[str] = "bumpy"

    def __post_init__(self) -> None:
        if not isinstance(self.base, Terrain) or isinstance(self.base, Bumpy):
            raise ValueError(
                f"Bumpy needs a non-bumpy Terrain as base, got {self.base!r}."
            )
        tile = positive("tile", self.tile)
        _set(self, "tile", tile)
        _set(self, "max_height", nonnegative("max_height", self.max_height))
        cell = positive("cell", self.cell)
        if cell > tile:
            raise ValueError(f"cell ({cell}) must not exceed tile ({tile}).")
        _set(self, "cell", cell)
        try:
            seed = operator.index(self.seed)
        except TypeError:
            raise ValueError(f"seed must be an integer, got {self.seed!r}.") from None
        if seed < 0:
            raise ValueError(f"seed must be >= 0, got {seed}.")
        _set(self, "seed", seed)
        extent = self.extent
        if extent is None:
            if isinstance(self.base, RampCourse):
                hw = 0.5 * self.base.width
                extent = (-1.0, self.base.course_length + 1.0, -hw, hw)
            else:
                extent = (-12.0, 12.0, -12.0, 12.0)
        x0, x1, y0, y1 = _box("extent", extent)
        snapped = (
            math.floor(x0 / tile + 1e-9) * tile,
            math.ceil(x1 / tile - 1e-9) * tile,
            math.floor(y0 / tile + 1e-9) * tile,
            math.ceil(y1 / tile - 1e-9) * tile,
        )
        _set(self, "extent", snapped)
        x0, x1, y0, y1 = snapped
        _check_grid_size("Bumpy", round((x1 - x0) / cell), round((y1 - y0) / cell))

    @cached_property
    def tile_heights(self) -> FloatArray:
        """(ny, nx) tile heights (m); tile (j, i) covers ``extent[0] + i tile`` ..."""
        x0, x1, y0, y1 = self.extent
        nx = round((x1 - x0) / self.tile)
        ny = round((y1 - y0) / self.tile)
        rng = np.random.default_rng(self.seed)
        return rng.uniform(0.0, self.max_height, size=(ny, nx))

    def bump(self, x: ArrayLike, y: ArrayLike) -> FloatArray:
        """Piecewise-constant tile height at (x, y); 0 outside the extent."""
        xa, ya = _xy(x, y)
        x0, x1, y0, y1 = self.extent
        th = self.tile_heights
        i = np.floor((xa - x0) / self.tile).astype(np.intp)
        j = np.floor((ya - y0) / self.tile).astype(np.intp)
        inside = (i >= 0) & (i < th.shape[1]) & (j >= 0) & (j < th.shape[0])
        vals = th[np.clip(j, 0, th.shape[0] - 1), np.clip(i, 0, th.shape[1] - 1)]
        return np.where(inside, vals, 0.0)

    @cached_property
    def _grid(self) -> _Grid:
        x0, x1, y0, y1 = self.extent
        nx = max(round((x1 - x0) / self.cell), 2)
        ny = max(round((y1 - y0) / self.cell), 2)
        # Cell centres: tile edges fall midway between grid points.
        xs = x0 + (np.arange(nx) + 0.5) * ((x1 - x0) / nx)
        ys = y0 + (np.arange(ny) + 0.5) * ((y1 - y0) / ny)
        gx, gy = np.meshgrid(xs, ys)
        return _Grid(xs, ys, self.base.height(gx, gy) + self.bump(gx, gy))

    @property
    def heightfield(self) -> bool:  # type: ignore[override]
        """The nominal ground is the base's."""
        return self.base.heightfield

    def height(self, x: ArrayLike, y: ArrayLike, *, nominal: bool = True) -> FloatArray:
        """Base height (nominal=True) or the plant's bumpy ground (nominal=False)."""
        xa, ya = _xy(x, y)
        h = self.base.height(xa, ya)
        if nominal:
            return h
        surf, inside = self._grid.interpolate(xa, ya)
        return np.where(inside, np.maximum(h, surf), h)

    def _height(self, x: FloatArray, y: FloatArray) -> FloatArray:
        return self.base.height(x, y)

    def _gradient(self, x: FloatArray, y: FloatArray) -> tuple[FloatArray, FloatArray]:
        return self.base.gradient(x, y)

    def add_to_spec(self, spec: mujoco.MjSpec, *, nominal: bool) -> None:
        self.base.add_to_spec(spec, nominal=nominal)
        if not nominal and self.max_height > 0.0:
            self._grid.add_to_spec(spec, "bumps", "bumps")


# ----------------------------------------------------------------------------------
# Construction from data and names

__all__ = [
    "CONAFFINITY",
    "CONTYPE",
    "FRICTION",
    "Bumpy",
    "Flat",
    "RampCourse",
    "Slope",
    "SlopedField",
    "Terrain",
]
