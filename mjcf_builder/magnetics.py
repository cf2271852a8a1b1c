"""Force between the two robots' permanent magnets, from magnetostatics.

The simulation needs a force law for the front robot's magnet facing the back robot's magnet
(identical magnets, opposite poles facing, both magnetised along the common axis). This module
computes it from the field of uniformly magnetised NdFeB (rigid magnetisation, relative
permeability 1, no steel nearby), so the law comes from geometry and grade instead of a guess.

Three independent routes, which the tests check against each other:

* ``"magpylib-force"``: magpylib-force meshes the second magnet into point dipoles and
  sums m . grad B of the first magnet's analytic field. General (blocks, sideways offsets) but the
  volume mesh converges slowly at contact: about 1-2 % low there, below 1 % from 0.5 mm on.
* ``"surface-charge"`` (default, ``DEFAULT_METHOD``): for a uniformly magnetised body the force
  is the field of the first magnet integrated over the second one's pole faces,
  F = M (int_top B dA - int_bottom B dA). A 2-D Gauss quadrature of magpylib's analytic field;
  agrees with the closed form to 1e-6, contact included, about 100 times faster (coaxial).
* :func:`closed_form_axial_force`: Vokoun et al. (2009) for coaxial discs.

Everything is SI: metres, tesla, newtons, kilograms. magpylib is imported inside the functions so
that importing this module stays cheap.
"""

import functools
import hashlib
import json
import math
import os
import tempfile
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from importlib import metadata
from pathlib import Path

import numpy as np

from roach_design.core.errors import DesignError
from roach_design.core.materials import GRADES, MAGNET_SHAPES, NDFEB_DENSITY_KG_M3

SHAPES = MAGNET_SHAPES

MU0_H_M = 1.25663706127e-6  # vacuum permeability, CODATA 2022 (the value magpylib 5+ uses)
METHODS = ("magpylib-force", "surface-charge")
DEFAULT_METHOD = "surface-charge"  # exact for uniform magnetisation, 100x faster; tests cross-check
# magpylib-force cells in the second magnet: 1.1-1.3 % low at contact for 6-10 mm discs and
# blocks (2.4 % for a thin 12 x 2 mm disc), within 0.6 % from 0.5 mm on; about 1 s for 25 gaps.
# Doubling it buys little (the contact error falls roughly as meshing^-1/3).
DEFAULT_MESHING = 5000
# Bump when a change alters the numbers, so stale disk-cache entries are not reused.
METHOD_VERSION = 1


def _not_allowed(field: str, value: object, allowed: Sequence[str]) -> DesignError:
    return DesignError(f"magnets.{field}", value, f"one of {', '.join(allowed)}")


@dataclass(frozen=True)
class MagnetSpec:
    """One of the two identical magnets: shape, size and grade.

    ``shape`` is ``"disc"`` (a cylinder of diameter ``diameter_m``) or ``"block"`` (a square face
    ``diameter_m`` x ``diameter_m``); either way magnetised through ``thickness_m``.
    """

    shape: str
    diameter_m: float
    thickness_m: float
    grade: str

    def __post_init__(self) -> None:
        if self.shape not in SHAPES:
            raise _not_allowed("shape", self.shape, SHAPES)
        if self.grade not in GRADES:
            raise _not_allowed("grade", self.grade, tuple(GRADES))
        for field in ("diameter_m", "thickness_m"):
            value = getattr(self, field)
            if (
                isinstance(value, bool)
                or not isinstance(value, int | float)
                or not (math.isfinite(value) and value > 0)
            ):
                raise DesignError(f"magnets.{field}", value, "a positive length in metres")

    @property
    def remanence_t(self) -> float:
        return GRADES[self.grade]

    @property
    def face_area_m2(self) -> float:
        if self.shape == "disc":
            return math.pi * self.diameter_m**2 / 4
        return self.diameter_m**2

    @property
    def volume_m3(self) -> float:
        return self.face_area_m2 * self.thickness_m

    @property
    def mass_kg(self) -> float:
        return NDFEB_DENSITY_KG_M3 * self.volume_m3


def _magnet(spec: MagnetSpec, position_m: Sequence[float] = (0.0, 0.0, 0.0)):
    """The magpylib object for ``spec``, magnetised along +z, centred at ``position_m``."""
    import magpylib

    polarization = (0.0, 0.0, spec.remanence_t)
    if spec.shape == "disc":
        return magpylib.magnet.Cylinder(
            polarization=polarization, dimension=(spec.diameter_m, spec.thickness_m), position=position_m
        )
    return magpylib.magnet.Cuboid(
        polarization=polarization,
        dimension=(spec.diameter_m, spec.diameter_m, spec.thickness_m),
        position=position_m,
    )


def _forces_magpylib_force(spec: MagnetSpec, gaps_m: np.ndarray, lateral_m: float, meshing: int) -> np.ndarray:
    """Force (N, xyz) on the second magnet for each gap: one getFT call with one target per gap."""
    import magpylib_force

    source = _magnet(spec)
    targets = []
    for gap in gaps_m:
        target = _magnet(spec, (lateral_m, 0.0, spec.thickness_m + gap))
        target.meshing = meshing
        targets.append(target)
    # Finite-difference step for grad B, relative to the magnet size as magpylib-force advises.
    eps = 1e-5 * min(spec.diameter_m, spec.thickness_m)
    # The anchor only moves the torque, which is not used; giving one avoids getFT's warning.
    ft = magpylib_force.getFT(source, targets, anchor=np.zeros(3), eps=eps, squeeze=False)
    return ft[:, 0, :]


def _gauss(a: float, b: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    nodes, weights = np.polynomial.legendre.leggauss(n)
    return (nodes + 1) * (b - a) / 2 + a, weights * (b - a) / 2


def _pieces(a: float, b: float, cuts: Sequence[float], n: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Legendre on [a, b], split at ``cuts`` so each piece's integrand is smooth inside."""
    edges = [a, *sorted(c for c in cuts if a < c < b), b]
    parts = [_gauss(lo, hi, n) for lo, hi in zip(edges[:-1], edges[1:], strict=True)]
    return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])


def _face_quadrature(spec: MagnetSpec, lateral_m: float, n: int = 32) -> tuple[np.ndarray, np.ndarray]:
    """Points (x, y) relative to the second magnet's axis, and weights (m^2), covering one pole face.

    The first magnet's edge is a line of singular field (B across it is log-singular); where it
    crosses the face, the quadrature is split along it so that Gauss-Legendre keeps its accuracy.
    """
    if spec.shape == "block":
        half = spec.diameter_m / 2
        # The first magnet's edges x = +-half, seen from the second magnet's axis.
        x, w_x = _pieces(-half, half, (-half - lateral_m, half - lateral_m), n)
        y, w_y = _gauss(-half, half, n)
        xx, yy = np.meshgrid(x, y, indexing="ij")
        return np.column_stack([xx.ravel(), yy.ravel()]), np.outer(w_x, w_y).ravel()
    radius = spec.diameter_m / 2
    # B_z is axisymmetric when coaxial, so a few symmetric angles are exact; otherwise the
    # periodic trapezoid rule in angle.
    n_phi = 4 if lateral_m == 0.0 else 8 * n
    phi = (np.arange(n_phi) + 0.5) * 2 * np.pi / n_phi
    xs, ys, ws = [], [], []
    for angle in phi:
        # Where the ray from the second magnet's axis crosses the first magnet's rim.
        under_root = radius**2 - (lateral_m * math.sin(angle)) ** 2
        cuts = (-lateral_m * math.cos(angle) + math.sqrt(under_root),) if under_root > 0 and lateral_m != 0.0 else ()
        r, w_r = _pieces(0.0, radius, cuts, n)
        xs.append(r * math.cos(angle))
        ys.append(r * math.sin(angle))
        ws.append(w_r * r * 2 * np.pi / n_phi)
    return np.column_stack([np.concatenate(xs), np.concatenate(ys)]), np.concatenate(ws)


def _forces_surface_charge(spec: MagnetSpec, gaps_m: np.ndarray, lateral_m: float) -> np.ndarray:
    """Force (N, xyz) on the second magnet: M times the first magnet's B summed over its pole faces.

    Exact for rigid uniform magnetisation (F = int (M . grad) B dV = M (int_top B - int_bottom B) dA
    since curl B = 0 outside the first magnet); B is continuous across the faces, so evaluating it
    on the touching face at contact is fine.
    """
    import magpylib

    xy, w = _face_quadrature(spec, lateral_m)
    h = spec.thickness_m
    centres_z = h + gaps_m
    # A hair off the faces so no point sits exactly on a surface or edge of the first magnet.
    nudge = 1e-9 * h
    faces = []
    for z_face in (centres_z + h / 2 + nudge, centres_z - h / 2 + nudge):
        pts = np.empty((gaps_m.size, xy.shape[0], 3))
        pts[:, :, 0] = xy[:, 0] + lateral_m
        pts[:, :, 1] = xy[:, 1]
        pts[:, :, 2] = z_face[:, None]
        faces.append(pts.reshape(-1, 3))
    b = magpylib.getB(_magnet(spec), np.concatenate(faces)).reshape(2, gaps_m.size, -1, 3)
    magnetisation_a_m = spec.remanence_t / MU0_H_M
    return magnetisation_a_m * np.einsum("gpk,p->gk", b[0] - b[1], w)


def _forces(spec: MagnetSpec, gaps_m: Sequence[float], lateral_m: float, method: str, meshing: int) -> np.ndarray:
    gaps = np.asarray(gaps_m, dtype=float).reshape(-1)
    if gaps.size and (not np.all(np.isfinite(gaps)) or gaps.min() < 0):
        raise ValueError(f"gaps_m must be finite and >= 0 (the magnets cannot overlap), got {gaps.tolist()}")
    if not math.isfinite(lateral_m):
        raise ValueError(f"lateral_m must be finite, got {lateral_m!r}")
    if gaps.size == 0:
        return np.zeros((0, 3))
    if method == "magpylib-force":
        return _forces_magpylib_force(spec, gaps, float(lateral_m), meshing)
    if method == "surface-charge":
        return _forces_surface_charge(spec, gaps, float(lateral_m))
    raise ValueError(f"method {method!r} is not allowed: one of {', '.join(METHODS)}")


def force_curve(
    spec: MagnetSpec,
    gaps_m: Sequence[float],
    lateral_m: float = 0.0,
    *,
    method: str = DEFAULT_METHOD,
    meshing: int = DEFAULT_MESHING,
) -> np.ndarray:
    """Attractive force (N, positive = pulling together) along the axis between two identical magnets.

    ``gaps_m`` are face-to-face gaps; the second magnet is shifted sideways by ``lateral_m`` (its
    faces stay parallel). By ``DEFAULT_METHOD`` (surface charges on magpylib's field) unless
    ``method`` says otherwise; see the module docstring for the accuracy of each.
    """
    return -_forces(spec, gaps_m, lateral_m, method, meshing)[:, 2]


def lateral_force(
    spec: MagnetSpec,
    gap_m: float,
    lateral_m: float,
    *,
    method: str = DEFAULT_METHOD,
    meshing: int = DEFAULT_MESHING,
) -> float:
    """Sideways force (N) on the shifted magnet, positive = pulling it back towards coaxial."""
    if lateral_m == 0.0:
        return 0.0  # zero by symmetry; the mesh would only return round-off
    f_x = _forces(spec, [gap_m], lateral_m, method, meshing)[0, 0]
    return float(-math.copysign(1.0, lateral_m) * f_x)


def _vokoun_integral(x_end: float, d_r: float, l1_r: float, l2_r: float) -> float:
    """int_0^inf J1(x)^2 / x e^(-x d/R) (1 - e^(-x L1/R)) (1 - e^(-x L2/R)) dx (all lengths over R)."""
    from scipy import integrate, special

    def integrand(x: float) -> float:
        return special.j1(x) ** 2 / x * math.exp(-x * d_r) * -math.expm1(-x * l1_r) * -math.expm1(-x * l2_r)

    # J1^2 oscillates with period pi: integrate in 20 pi pieces so quad never spans many wiggles.
    edges = np.linspace(0.0, x_end, max(2, int(math.ceil(x_end / (20 * math.pi))) + 1))
    total = sum(integrate.quad(integrand, a, b, limit=200)[0] for a, b in zip(edges[:-1], edges[1:], strict=True))
    # Beyond x_end, J1(x)^2 -> (1 - sin 2x) / (pi x) and the thickness factors -> 1: the mean part
    # integrates to E2(x_end d/R) / (pi x_end); the oscillating rest is O(x_end^-2).
    tail = special.expn(2, x_end * d_r) / (math.pi * x_end) if d_r > 0 else 1 / (math.pi * x_end)
    return total + tail


def closed_form_axial_force(spec: MagnetSpec, gaps_m: Sequence[float]) -> np.ndarray:
    """Attractive force (N) between two coaxial discs, Vokoun et al. (2009), by quadrature.

    Vokoun, Beleggia, Heller, Sittner, J. Magn. Magn. Mater. 321, 3758 (2009):
    F(d) = pi mu0 M^2 R^2 int_0^inf J1(qR)^2 / q e^(-qd) (1 - e^(-q L1)) (1 - e^(-q L2)) dq,
    M = Br / mu0. Check of the prefactor: at d = 0, L -> inf the integral is 1/2, giving
    mu0 M^2 / 2 * pi R^2 = Br^2 / (2 mu0) * face area, the pressure between touching long magnets.
    """
    if spec.shape != "disc":
        raise ValueError(f"closed_form_axial_force needs a disc, not shape {spec.shape!r}")
    radius = spec.diameter_m / 2
    l_r = spec.thickness_m / radius
    magnetisation_a_m = spec.remanence_t / MU0_H_M
    prefactor = math.pi * MU0_H_M * magnetisation_a_m**2 * radius**2
    out = []
    for gap in np.asarray(gaps_m, dtype=float).reshape(-1):
        if not (math.isfinite(gap) and gap >= 0):
            raise ValueError(f"gaps_m must be finite and >= 0, got {gap!r}")
        d_r = gap / radius
        # exp(-x d/R) < e^-60 past 60 R/d: nothing left to integrate there.
        x_end = 200 * math.pi if d_r == 0 else min(200 * math.pi, 60 / d_r)
        out.append(prefactor * _vokoun_integral(x_end, d_r, l_r, l_r))
    return np.array(out)


def contact_force_n(spec: MagnetSpec) -> float:
    """Pull (N) between the two magnets touching face to face, coaxial."""
    return float(cached_force_curve(spec, (0.0,))[0])


def smallest_gap_for_force(spec: MagnetSpec, force_n: float) -> float:
    """Gap (m) at which the coaxial pull has fallen to ``force_n``: the pull is larger at every smaller gap.

    Raises ValueError when ``force_n`` is not positive or exceeds the contact force.
    """
    from scipy import optimize

    if not (math.isfinite(force_n) and force_n > 0):
        raise ValueError(f"force_n must be a positive finite force, got {force_n!r}")
    contact = float(force_curve(spec, [0.0])[0])
    if force_n > contact:
        raise ValueError(f"force_n = {force_n} N exceeds the contact force {contact:.4g} N of {spec}")
    if force_n == contact:
        return 0.0

    def excess(gap: float) -> float:
        return float(force_curve(spec, [gap])[0]) - force_n

    upper = spec.thickness_m
    while excess(upper) > 0:  # far field falls as gap^-4, so this doubles only a few times
        upper *= 2
    return float(optimize.brentq(excess, 0.0, upper, xtol=1e-7))


def cache_dir() -> Path:
    """Where force curves persist: ``$ROACH_DESIGN_CACHE/magnets`` or ``~/.cache/roach-design/magnets``."""
    root = os.environ.get("ROACH_DESIGN_CACHE")
    return (Path(root) if root else Path.home() / ".cache" / "roach-design") / "magnets"


def _cache_key(spec: MagnetSpec, gaps_m: tuple[float, ...]) -> dict:
    return {
        "spec": asdict(spec),
        "remanence_t": spec.remanence_t,
        "gaps_m": list(gaps_m),
        "method": DEFAULT_METHOD,
        "meshing": DEFAULT_MESHING,
        "method_version": METHOD_VERSION,
        "magpylib": metadata.version("magpylib"),
        "magpylib_force": metadata.version("magpylib-force"),
    }


@functools.lru_cache(maxsize=256)
def cached_force_curve(spec: MagnetSpec, gaps_m: tuple[float, ...]) -> np.ndarray:
    """``force_curve(spec, gaps_m)`` (coaxial), memoised in-process and on disk under :func:`cache_dir`.

    Designs are re-evaluated across processes (study workers), so a curve costs its magnetostatics
    once per machine. The file is keyed by a hash of spec, gaps, method and library versions; an
    unreadable or mismatching file is ignored and rewritten. The array is read-only because the
    in-process cache hands the same object to every caller.
    """
    gaps = tuple(float(g) for g in gaps_m)
    key = _cache_key(spec, gaps)
    digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:24]
    path = cache_dir() / f"{digest}.json"
    force = None
    try:
        stored = json.loads(path.read_text())
        if stored["key"] == key and len(stored["force_n"]) == len(gaps):
            force = np.array(stored["force_n"], dtype=float)
    except (OSError, ValueError, KeyError, TypeError):
        pass  # missing or corrupt: recompute below
    if force is None:
        force = force_curve(spec, gaps)
        try:  # write then rename, so a concurrent reader never sees half a file
            path.parent.mkdir(parents=True, exist_ok=True)
            with tempfile.NamedTemporaryFile("w", dir=path.parent, suffix=".tmp", delete=False) as tmp:
                json.dump({"key": key, "force_n": force.tolist()}, tmp)
            os.replace(tmp.name, path)
        except OSError:
            pass  # an unwritable cache only costs the recomputation next time
    force.flags.writeable = False
    return force
