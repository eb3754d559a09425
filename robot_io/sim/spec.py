"""Scene specs: the JSON that describes a tabletop arrangement, and random arrangements.

A spec needs no code to write; see README "Writing a scene". Units are metres and degrees;
poses are on the table top (z is derived from each object's resting height).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from robot_io.sim.objects import OBJECT_TYPES, footprint_radius_m


class SpecError(ValueError):
    """A scene spec that cannot be built; the message names the field and the problem."""


@dataclass(frozen=True)
class TableSpec:
    center_xy_m: tuple[float, float] = (0.45, 0.0)  # table centre in the world [m]
    size_xy_m: tuple[float, float] = (1.4, 1.4)  # table top extent [m]
    height_m: float = 0.0  # world z of the table top [m]; the robot base stands on it
    color: tuple[float, float, float] = (0.62, 0.5, 0.38)  # RGB in [0, 1]


@dataclass(frozen=True)
class ObjectSpec:
    type: str  # one of OBJECT_TYPES
    name: str  # unique; the semantic name the labels carry ("mug")
    xy_m: tuple[float, float]  # position on the table [m]
    yaw_deg: float = 0.0  # rotation about world +z [deg]
    color: tuple[float, float, float] | None = None  # RGB in [0, 1]; None = type default
    size: dict[str, float] = field(default_factory=dict)  # type-specific size parameters [m]


@dataclass(frozen=True)
class SceneSpec:
    objects: tuple[ObjectSpec, ...]
    table: TableSpec = TableSpec()
    name: str = "tabletop"

    def to_json(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "table": {
                "center_xy_m": list(self.table.center_xy_m),
                "size_xy_m": list(self.table.size_xy_m),
                "height_m": self.table.height_m,
                "color": list(self.table.color),
            },
            "objects": [
                {
                    "type": o.type,
                    "name": o.name,
                    "xy_m": list(o.xy_m),
                    "yaw_deg": o.yaw_deg,
                    **({"color": list(o.color)} if o.color is not None else {}),
                    **({"size": dict(o.size)} if o.size else {}),
                }
                for o in self.objects
            ],
        }

    def object(self, name: str) -> ObjectSpec:
        for o in self.objects:
            if o.name == name:
                return o
        raise KeyError(f"no object named {name!r} in scene {self.name!r}")


def _vec(value: Any, n: int, where: str) -> tuple[float, ...]:
    if not isinstance(value, (list, tuple)) or len(value) != n:
        raise SpecError(f"{where}: expected a list of {n} numbers, got {value!r}")
    try:
        out = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise SpecError(f"{where}: expected numbers, got {value!r}") from None
    if not all(math.isfinite(v) for v in out):
        raise SpecError(f"{where}: values must be finite, got {value!r}")
    return out


def _check_keys(d: dict, allowed: set[str], where: str) -> None:
    unknown = set(d) - allowed
    if unknown:
        raise SpecError(f"{where}: unknown field(s) {sorted(unknown)}; allowed: {sorted(allowed)}")


def parse_spec(data: dict[str, Any], *, source: str = "spec") -> SceneSpec:
    """Validate a spec dictionary (as loaded from JSON) and return a :class:`SceneSpec`."""
    if not isinstance(data, dict):
        raise SpecError(f"{source}: a scene spec is a JSON object, got {type(data).__name__}")
    _check_keys(data, {"name", "table", "objects"}, source)
    t = data.get("table", {})
    _check_keys(t, {"center_xy_m", "size_xy_m", "height_m", "color"}, f"{source}: table")
    default = TableSpec()
    table = TableSpec(
        center_xy_m=_vec(
            t.get("center_xy_m", default.center_xy_m), 2, f"{source}: table.center_xy_m"
        ),
        size_xy_m=_vec(t.get("size_xy_m", default.size_xy_m), 2, f"{source}: table.size_xy_m"),
        height_m=_vec([t.get("height_m", default.height_m)], 1, f"{source}: table.height_m")[0],
        color=_vec(t.get("color", default.color), 3, f"{source}: table.color"),
    )
    if min(table.size_xy_m) <= 0:
        raise SpecError(f"{source}: table.size_xy_m must be positive, got {table.size_xy_m}")
    objs = data.get("objects")
    if not isinstance(objs, list) or not objs:
        raise SpecError(f"{source}: 'objects' must be a non-empty list")
    out: list[ObjectSpec] = []
    names: set[str] = set()
    for i, o in enumerate(objs):
        where = f"{source}: objects[{i}]"
        if not isinstance(o, dict):
            raise SpecError(f"{where}: expected an object, got {o!r}")
        _check_keys(o, {"type", "name", "xy_m", "yaw_deg", "color", "size"}, where)
        kind = o.get("type")
        if kind not in OBJECT_TYPES:
            raise SpecError(f"{where}.type: {kind!r} is not one of {sorted(OBJECT_TYPES)}")
        name = str(o.get("name", kind))
        if not name or "/" in name or name in names or name in ("table", "robot", "background"):
            raise SpecError(f"{where}.name: {name!r} must be unique, non-empty, without '/'")
        names.add(name)
        size = o.get("size", {})
        if not isinstance(size, dict):
            raise SpecError(f"{where}.size: expected an object of size parameters, got {size!r}")
        allowed = set(OBJECT_TYPES[kind].defaults)
        _check_keys(size, allowed, f"{where}.size")
        for k, v in size.items():
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise SpecError(f"{where}.size.{k}: must be a positive number of metres, got {v!r}")
        if "xy_m" not in o:
            raise SpecError(f"{where}: missing 'xy_m' (position on the table in metres)")
        out.append(
            ObjectSpec(
                type=kind,
                name=name,
                xy_m=_vec(o["xy_m"], 2, f"{where}.xy_m"),
                yaw_deg=_vec([o.get("yaw_deg", 0.0)], 1, f"{where}.yaw_deg")[0],
                color=_vec(o["color"], 3, f"{where}.color") if "color" in o else None,
                size={k: float(v) for k, v in size.items()},
            )
        )
    return SceneSpec(objects=tuple(out), table=table, name=str(data.get("name", "tabletop")))


def load_spec(path: str | Path) -> SceneSpec:
    """Read and validate a scene spec JSON file."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise SpecError(f"{path}: scene spec not found") from None
    except json.JSONDecodeError as e:
        raise SpecError(f"{path}: not valid JSON ({e})") from None
    return parse_spec(data, source=str(path))


# Where random arrangements put objects: in front of the robot, within comfortable reach.
_WORKSPACE_X_M = (0.35, 0.68)
_WORKSPACE_Y_M = (-0.32, 0.32)


_DEFAULT_NAMES = {"toy_block": "block", "cabinet": "drawer"}


def random_spec(
    seed: int,
    *,
    types: tuple[str, ...] = ("mug", "screwdriver", "pan", "toy_block"),
    with_cabinet: bool = True,
    clearance_m: float = 0.03,
) -> SceneSpec:
    """A random, non-overlapping arrangement of ``types`` (one each), reproducible from ``seed``."""
    rng = np.random.default_rng(seed)
    for _ in range(200):  # greedy placement can paint itself into a corner: start again
        objects: list[ObjectSpec] = []
        placed: list[tuple[float, float, float]] = []  # (x, y, radius)
        if with_cabinet:
            # The cabinet stands at the side, its drawer facing the robot, so the handle stays
            # reachable and the cabinet does not hide the other objects from the wrist camera.
            side = 1.0 if rng.random() < 0.5 else -1.0
            cab = ObjectSpec("cabinet", "drawer", xy_m=(0.62, 0.42 * side), yaw_deg=180.0)
            placed.append((*cab.xy_m, footprint_radius_m(cab.type, cab.size)))
            objects.append(cab)
        # Largest first: they are the hardest to fit.
        for kind in sorted(types, key=lambda k: -footprint_radius_m(k, {})):
            r = footprint_radius_m(kind, {})
            for _ in range(100):
                x, y = rng.uniform(*_WORKSPACE_X_M), rng.uniform(*_WORKSPACE_Y_M)
                if all(math.hypot(x - px, y - py) > r + pr + clearance_m for px, py, pr in placed):
                    break
            else:
                break
            placed.append((x, y, r))
            objects.append(
                ObjectSpec(
                    kind,
                    _DEFAULT_NAMES.get(kind, kind),
                    xy_m=(x, y),
                    yaw_deg=float(rng.uniform(-180, 180)),
                )
            )
        else:
            order = {k: i for i, k in enumerate(("cabinet", *types))}
            objects.sort(key=lambda o: order[o.type])
            return SceneSpec(objects=tuple(objects), name=f"random-{seed}")
    raise SpecError(
        f"seed {seed}: could not place {list(types)} without overlap; use fewer objects"
    )
