"""The knife-material contact model of the cutting station, and its library of materials and knives.

Axes are those of thesis Fig. 3.4: X along the blade (sawing), Y normal to the blade, Z up. The item
stands on the board (z = 0) with its top at z = H; its centre is at x = 0. The knife's reference point is
the middle of its edge at (x, z); the edge is e = H - z deep in the item. The model keeps one state, the
crack depth c (how far the item is cut, never decreasing), and each 1 ms step gives the force the item
exerts on the knife:

  engaged length   L = overlap of the blade [x - Lb/2, x + Lb/2] with the item [-w/2, w/2], where w is
                   the width at the edge's depth (block: W; round: W * max(0.2, 2 sqrt(f (1 - f))), f = e/H)
  deformation      while the edge is below the crack (delta = e - c > 0) the material pushes back
                   F_el = k m_k L delta - b v_z,   b = 2 zeta sqrt(k m_k L M)          (+Z, elastic + loss)
  fracture         the crack advances when F_el exceeds F_f = G m_G theta s L phi, so delta stays at
                   F_f / (k m_k L): deformation first, fracture at the threshold
                   theta = max(0.3, 1 + alpha (T0 - T))                  colder is tougher (temperature)
                   phi = max(0.2, 1 / sqrt(1 + (g xi)^2)), xi = |v_x| / (|v_z| + v0)
                   sawing lowers the force needed (slice/push ratio xi; g = slice_gain * knife.slice_factor)
  blade friction   the cut faces press the blade sides with N = (p m_g + p_w tan(wedge/2) d) d L over the
                   enclosed depth d = min(c, e): static friction up to mu_s N holds the blade (stick,
                   |v| < 2 mm/s) and grows with the enclosed depth; once slipping, mu_k N < mu_s N opposes
                   the velocity in the X-Z plane (stick-slip), so sawing in X breaks the hold on Z too
  serration        a serrated edge adds F_x = -a L sin(2 pi x / pitch)
  board            below z = 0 a stiff board: F_z = k_b (-z) - d_b v_z

m_G, m_k, m_g are the multipliers of the layer at the crack front (skin, core, ...). The item is cut
through when c reaches H. Every parameter lives in cutting.toml (users add theirs with `--materials`).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import MISSING, dataclass, field, fields, replace
from pathlib import Path

from dlrobo.errors import BadInputError

LIBRARY = Path(__file__).with_name("cutting.toml")
STICK_SPEED_M_S = 2e-3
SLICE_V0_M_S = 0.02
BOARD_STIFFNESS_N_M, BOARD_DAMPING_NS_M = 2.0e4, 200.0


@dataclass(frozen=True)
class Layer:
    start: float  # depth fraction 0..1
    end: float
    toughness: float = 1.0
    stiffness: float = 1.0
    grip: float = 1.0


@dataclass(frozen=True)
class Material:
    name: str
    height_m: float
    width_m: float
    toughness_n_per_m: float
    stiffness_n_per_m2: float
    grip_pa: float
    mu_static: float
    mu_kinetic: float
    shape: str = "block"
    slice_gain: float = 1.0
    damping_ratio: float = 0.4
    temperature_c: float = 20.0
    temp_coeff_per_c: float = 0.0
    layers: tuple[Layer, ...] = field(default=())

    def layer_at(self, fraction: float) -> Layer | None:
        for layer in self.layers:
            if layer.start <= fraction < layer.end:
                return layer
        return None

    def width_at(self, fraction: float) -> float:
        if self.shape == "round":
            f = min(max(fraction, 0.0), 1.0)
            return self.width_m * max(0.2, 2.0 * math.sqrt(f * (1.0 - f)))
        return self.width_m

    def varied(self, size: float = 1.0, toughness: float = 1.0) -> Material:
        """The same material, an item `size` times as large and `toughness` times as tough."""
        return replace(
            self,
            height_m=self.height_m * size,
            width_m=self.width_m * size,
            toughness_n_per_m=self.toughness_n_per_m * toughness,
            stiffness_n_per_m2=self.stiffness_n_per_m2 * toughness,
        )


@dataclass(frozen=True)
class Knife:
    name: str
    blade_length_m: float
    sharpness: float = 1.0
    wedge_deg: float = 15.0
    wedge_pa_per_m: float = 2.0e5
    slice_factor: float = 1.0
    serration_pitch_m: float = 0.0
    serration_n_per_m: float = 0.0
    mass_kg: float = 0.06


_POSITIVE = {
    "height_m",
    "width_m",
    "toughness_n_per_m",
    "stiffness_n_per_m2",
    "blade_length_m",
    "sharpness",
    "mass_kg",
}


def _build(kind: type, name: str, entry: dict, source: str):
    where = f"{source}: [{'material' if kind is Material else 'knife'}.{name}]"
    known = {f.name for f in fields(kind)}
    values: dict = {"name": name}
    for key, value in entry.items():
        if key not in known or key == "name":
            raise BadInputError(f"{where}: unknown parameter {key!r}")
        if key == "layers":
            values[key] = tuple(_layer(where, i, layer) for i, layer in enumerate(value))
        elif key == "shape":
            if value not in ("block", "round"):
                raise BadInputError(f"{where}: shape must be 'block' or 'round', not {value!r}")
            values[key] = value
        else:
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                raise BadInputError(f"{where}: {key} must be a finite number, not {value!r}")
            if (key in _POSITIVE and value <= 0) or (key != "temperature_c" and value < 0):
                bound = "> 0" if key in _POSITIVE else ">= 0"
                raise BadInputError(f"{where}: {key} = {value} is impossible (must be {bound})")
            values[key] = float(value)
    missing = [f.name for f in fields(kind) if f.name not in values and f.default is MISSING]
    if missing:
        raise BadInputError(f"{where}: missing {', '.join(missing)}")
    built = kind(**values)
    if kind is Material and built.mu_kinetic > built.mu_static:
        raise BadInputError(f"{where}: mu_kinetic ({built.mu_kinetic}) must not exceed mu_static ({built.mu_static})")
    return built


def _layer(where: str, i: int, entry: dict) -> Layer:
    try:
        layer = Layer(
            start=float(entry["from"]),
            end=float(entry["to"]),
            toughness=float(entry.get("toughness", 1.0)),
            stiffness=float(entry.get("stiffness", 1.0)),
            grip=float(entry.get("grip", 1.0)),
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise BadInputError(f"{where}: layer {i} needs numeric 'from' and 'to' ({exc})") from None
    if not 0.0 <= layer.start < layer.end <= 1.0 or min(layer.toughness, layer.stiffness, layer.grip) <= 0:
        raise BadInputError(f"{where}: layer {i} must have 0 <= from < to <= 1 and positive multipliers")
    return layer


def load_library(extra: str | Path | None = None) -> tuple[dict[str, Material], dict[str, Knife]]:
    """The shipped materials and knives, plus (replacing same-named ones) those of the TOML file `extra`."""
    materials: dict[str, Material] = {}
    knives: dict[str, Knife] = {}
    for path in [LIBRARY] + ([Path(extra)] if extra is not None else []):
        try:
            data = tomllib.loads(Path(path).read_text())
        except FileNotFoundError:
            raise BadInputError(f"materials file {path} does not exist") from None
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise BadInputError(f"materials file {path} is not valid TOML: {exc}") from None
        unknown = set(data) - {"material", "knife"}
        if unknown:
            raise BadInputError(f"{path}: unknown table(s) {', '.join(sorted(unknown))} (use [material.X], [knife.X])")
        for name, entry in data.get("material", {}).items():
            materials[name] = _build(Material, name, entry, str(path))
        for name, entry in data.get("knife", {}).items():
            knives[name] = _build(Knife, name, entry, str(path))
    return materials, knives


class CuttingContact:
    """The forces one item exerts on the knife, step by step (module docstring: the equations)."""

    def __init__(self, material: Material, knife: Knife, moving_mass_kg: float, temperature_c: float | None = None):
        self.material, self.knife, self.mass = material, knife, moving_mass_kg
        temp = material.temperature_c if temperature_c is None else temperature_c
        self.temperature_c = temp
        self.theta = max(0.3, 1.0 + material.temp_coeff_per_c * (material.temperature_c - temp))
        self.wedge = knife.wedge_pa_per_m * math.tan(math.radians(knife.wedge_deg) / 2.0)
        self.gain = material.slice_gain * knife.slice_factor
        self.depth = 0.0  # crack depth c (m)

    @property
    def cut_through(self) -> bool:
        return self.depth >= self.material.height_m * 0.999

    def engaged_length(self, x: float, edge_depth: float) -> float:
        half_w = 0.5 * self.material.width_at(edge_depth / self.material.height_m)
        half_b = 0.5 * self.knife.blade_length_m
        return max(0.0, min(x + half_b, half_w) - max(x - half_b, -half_w))

    def fracture_force(self, length: float, vx: float, vz: float) -> float:
        """F_f: the edge force at which the crack advances, at the current crack front."""
        m = self.material
        layer = m.layer_at(self.depth / m.height_m)
        xi = abs(vx) / (abs(vz) + SLICE_V0_M_S)
        phi = max(0.2, 1.0 / math.sqrt(1.0 + (self.gain * xi) ** 2))
        toughness = m.toughness_n_per_m * (layer.toughness if layer else 1.0)
        return toughness * self.theta * self.knife.sharpness * length * phi

    def static_limit(self, x: float, z: float) -> float:
        """mu_s N: the largest tangential force the blade's sides hold without slipping."""
        return self.material.mu_static * self._normal(x, z)

    def _normal(self, x: float, z: float) -> float:
        m = self.material
        edge = m.height_m - z
        enclosed = max(0.0, min(self.depth, edge))
        if enclosed <= 0.0:
            return 0.0
        layer = m.layer_at(self.depth / m.height_m)
        grip = m.grip_pa * (layer.grip if layer else 1.0)
        return (grip + self.wedge * enclosed) * enclosed * self.engaged_length(x, enclosed * 0.5)

    def force(self, x: float, z: float, vx: float, vz: float, applied_x: float, applied_z: float):
        """(F_x, F_z, stuck): the item's force on the knife for this step, given the knife's state and the
        other forces on it (for static friction); `stuck` says the blade is held (velocity to zero)."""
        m = self.material
        edge = m.height_m - z
        fx = fz = 0.0
        length = self.engaged_length(x, edge) if edge > 0.0 else 0.0
        if length > 0.0 and edge > self.depth:
            layer = m.layer_at(self.depth / m.height_m)
            k = m.stiffness_n_per_m2 * (layer.stiffness if layer else 1.0) * length
            threshold = self.fracture_force(length, vx, vz)
            if k * (edge - self.depth) > threshold:  # fracture: the crack follows the edge
                self.depth = min(m.height_m, edge - threshold / k)
            if edge >= m.height_m:  # the edge is on the board: the last of the item is severed
                self.depth = m.height_m
            fz += k * (edge - self.depth) - 2.0 * m.damping_ratio * math.sqrt(k * self.mass) * vz
        if self.knife.serration_pitch_m > 0.0 and length > 0.0 and self.depth > 0.0:
            fx -= self.knife.serration_n_per_m * length * math.sin(2.0 * math.pi * x / self.knife.serration_pitch_m)
        if z < 0.0:
            fz += BOARD_STIFFNESS_N_M * -z - BOARD_DAMPING_NS_M * vz
        normal = self._normal(x, z)
        if normal <= 0.0:
            return fx, fz, False
        tx, tz = applied_x + fx, applied_z + fz
        speed = math.hypot(vx, vz)
        if speed < STICK_SPEED_M_S and math.hypot(tx, tz) <= m.mu_static * normal:
            return fx - tx, fz - tz, True  # stick: friction balances everything else
        kinetic = m.mu_kinetic * normal
        if speed >= STICK_SPEED_M_S:
            dx, dz = vx / speed, vz / speed
        else:  # breaking away: kinetic friction opposes the net force
            t = math.hypot(tx, tz)
            dx, dz = tx / t, tz / t
        return fx - kinetic * dx, fz - kinetic * dz, False
