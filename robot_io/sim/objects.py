"""The object library: tabletop objects made of MuJoCo primitives with named parts.

Every geom is named ``<object>::<part>::<k>`` so that renders can be labelled per pixel by
object and part. Each object's local frame has its origin on the table top under the object,
+z up; a spec's ``yaw_deg`` turns it about +z. Sizes are in metres.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Callable
from dataclasses import dataclass

GEOM_SEP = "::"


@dataclass(frozen=True)
class ObjectType:
    defaults: dict[str, float]  # size parameters [m] and their defaults
    parts: tuple[str, ...]  # part names, in label order
    colors: dict[str, tuple[float, float, float]]  # default RGB per part
    free: bool  # True: a free body that physics (and perturb) can move
    build: Callable[[ET.Element, str, dict[str, float], Callable[[str], str]], None]
    radius: Callable[[dict[str, float]], float]  # footprint radius [m] for placement


def _g(parent: ET.Element, obj: str, part: str, k: int, material: Callable[[str], str], **attrs):
    attrs = {
        key: (" ".join(f"{v:.6g}" for v in val) if isinstance(val, tuple) else str(val))
        for key, val in attrs.items()
    }
    return ET.SubElement(
        parent, "geom", name=f"{obj}{GEOM_SEP}{part}{GEOM_SEP}{k}", material=material(part), **attrs
    )


def _yaw_quat(theta: float) -> tuple[float, float, float, float]:
    return (math.cos(theta / 2), 0.0, 0.0, math.sin(theta / 2))


def _ring(parent, obj, part, material, radius, height, wall, z0, n, start_k=0):
    """A thin cylindrical wall from boxes (MuJoCo has no hollow cylinder)."""
    half_t = radius * math.tan(math.pi / n) * 1.02
    for k in range(n):
        a = 2 * math.pi * k / n
        rc = radius - wall / 2
        _g(
            parent,
            obj,
            part,
            start_k + k,
            material,
            type="box",
            size=(wall / 2, half_t, height / 2),
            pos=(rc * math.cos(a), rc * math.sin(a), z0 + height / 2),
            quat=_yaw_quat(a),
        )


def _build_mug(body, name, s, material):
    r, h, w = s["radius_m"], s["height_m"], s["wall_m"]
    _g(body, name, "body", 0, material, type="cylinder", size=(r, w / 2), pos=(0, 0, w / 2))
    _ring(body, name, "body", material, r, h - w, w, w, n=18, start_k=1)
    reach, hw, t = s["handle_reach_m"], s["handle_width_m"], s["handle_thickness_m"]
    z_top, z_bot = 0.8 * h, 0.25 * h
    x0 = r - w / 2
    x_out = r + reach
    for k, z in enumerate((z_top, z_bot)):
        _g(
            body,
            name,
            "handle",
            k,
            material,
            type="box",
            size=((x_out - x0) / 2, hw / 2, t / 2),
            pos=((x0 + x_out) / 2, 0, z),
        )
    _g(
        body,
        name,
        "handle",
        2,
        material,
        type="box",
        size=(t / 2, hw / 2, (z_top - z_bot) / 2 + t / 2),
        pos=(x_out - t / 2, 0, (z_top + z_bot) / 2),
    )


def _build_screwdriver(body, name, s, material):
    lh, rh, ls, rs = (
        s["handle_length_m"],
        s["handle_radius_m"],
        s["shaft_length_m"],
        s["shaft_radius_m"],
    )
    along_x = (math.cos(math.pi / 4), 0.0, math.sin(math.pi / 4), 0.0)  # cylinder axis z -> x
    # A round handle would roll away at the slightest touch; flats top and bottom stop it.
    _g(
        body,
        name,
        "handle",
        0,
        material,
        type="cylinder",
        size=(rh, lh / 2),
        pos=(-lh / 2, 0, rh),
        quat=along_x,
    )
    _g(
        body,
        name,
        "handle",
        1,
        material,
        type="box",
        size=(lh / 2, rh * 0.75, rh),
        pos=(-lh / 2, 0, rh),
    )
    _g(
        body,
        name,
        "shaft",
        0,
        material,
        type="cylinder",
        size=(rs, ls / 2),
        pos=(ls / 2, 0, rh),
        quat=along_x,
    )


def _build_pan(body, name, s, material):
    r, h, w = s["head_radius_m"], s["head_height_m"], s["wall_m"]
    _g(body, name, "head", 0, material, type="cylinder", size=(r, w / 2), pos=(0, 0, w / 2))
    _ring(body, name, "head", material, r, h - w, w, w, n=24, start_k=1)
    L, hw, t = s["handle_length_m"], s["handle_width_m"], s["handle_thickness_m"]
    _g(
        body,
        name,
        "handle",
        0,
        material,
        type="box",
        size=(L / 2, hw / 2, t / 2),
        pos=(r + L / 2 - w, 0, h - t / 2),
    )


def _build_toy_block(body, name, s, material):
    a, b, c = s["size_x_m"], s["size_y_m"], s["size_z_m"]
    _g(body, name, "body", 0, material, type="box", size=(a / 2, b / 2, c / 2), pos=(0, 0, c / 2))
    rs = s["stud_radius_m"]
    for k, (dx, dy) in enumerate(((1, 1), (1, -1), (-1, 1), (-1, -1))):
        _g(
            body,
            name,
            "stud",
            k,
            material,
            type="cylinder",
            size=(rs, 0.006),
            pos=(dx * a / 4, dy * b / 4, c + 0.006),
        )


def _build_cabinet(body, name, s, material):
    W, D, H, w = s["width_m"], s["depth_m"], s["height_m"], s["wall_m"]
    # Carcass: the drawer opening faces local +x.
    boxes = [
        ((D / 2, W / 2, w / 2), (0, 0, w / 2)),  # bottom
        ((D / 2, W / 2, w / 2), (0, 0, H - w / 2)),  # top
        ((D / 2, w / 2, H / 2), (0, W / 2 - w / 2, H / 2)),  # left
        ((D / 2, w / 2, H / 2), (0, -W / 2 + w / 2, H / 2)),  # right
        ((w / 2, W / 2, H / 2), (-D / 2 + w / 2, 0, H / 2)),  # back
    ]
    for k, (size, pos) in enumerate(boxes):
        _g(body, name, "frame", k, material, type="box", size=size, pos=pos)
    gap = 0.003
    dw, dd, dh = W - 2 * w - 2 * gap, D - 2 * w, H - 2 * w - 2 * gap
    drawer = ET.SubElement(
        body, "body", name=f"{name}{GEOM_SEP}drawer", pos=f"{w / 2:.6g} 0 {w + gap:.6g}"
    )
    ET.SubElement(
        drawer,
        "joint",
        name=f"{name}{GEOM_SEP}slide",
        type="slide",
        axis="1 0 0",
        range=f"0 {s['drawer_travel_m']:.6g}",
        damping="8",
        frictionloss="0.5",
        limited="true",
    )
    dwall = 0.006
    inner = [
        ((dd / 2, dw / 2, dwall / 2), (0, 0, dwall / 2)),
        ((dd / 2, dwall / 2, dh * 0.4), (0, dw / 2 - dwall / 2, dh * 0.4)),
        ((dd / 2, dwall / 2, dh * 0.4), (0, -dw / 2 + dwall / 2, dh * 0.4)),
        ((dwall / 2, dw / 2, dh * 0.4), (-dd / 2 + dwall / 2, 0, dh * 0.4)),
    ]
    for k, (size, pos) in enumerate(inner):
        _g(drawer, name, "drawer", k, material, type="box", size=size, pos=pos, mass="0.1")
    # Front panel sits flush with the carcass front.
    _g(
        drawer,
        name,
        "front",
        0,
        material,
        type="box",
        size=(w / 2, W / 2 - w / 2, H / 2 - w / 2),
        pos=(dd / 2 + w / 2, 0, H / 2 - w - gap),
        mass="0.2",
    )
    L, t, off = s["handle_length_m"], s["handle_thickness_m"], s["handle_offset_m"]
    xh = dd / 2 + w + off
    zh = H / 2 - w - gap + 0.02
    _g(
        drawer,
        name,
        "handle",
        0,
        material,
        type="box",
        size=(t / 2, L / 2, t / 2),
        pos=(xh - t / 2, 0, zh),
        mass="0.05",
    )
    for k, sy in enumerate((1, -1)):
        _g(
            drawer,
            name,
            "handle",
            1 + k,
            material,
            type="box",
            size=(off / 2, t / 2, t / 2),
            pos=(dd / 2 + w + off / 2 - t / 2, sy * (L / 2 - t / 2), zh),
            mass="0.02",
        )


def _r_cyl_handle(s):  # mug
    return s["radius_m"] + s["handle_reach_m"]


OBJECT_TYPES: dict[str, ObjectType] = {
    "mug": ObjectType(
        defaults={
            "radius_m": 0.04,
            "height_m": 0.095,
            "wall_m": 0.006,
            "handle_reach_m": 0.038,
            "handle_width_m": 0.018,
            "handle_thickness_m": 0.011,
        },
        parts=("body", "handle"),
        colors={"body": (0.85, 0.2, 0.18), "handle": (0.85, 0.2, 0.18)},
        free=True,
        build=_build_mug,
        radius=_r_cyl_handle,
    ),
    "screwdriver": ObjectType(
        defaults={
            "handle_length_m": 0.10,
            "handle_radius_m": 0.016,
            "shaft_length_m": 0.11,
            "shaft_radius_m": 0.0045,
        },
        parts=("handle", "shaft"),
        colors={"handle": (0.95, 0.72, 0.08), "shaft": (0.7, 0.72, 0.76)},
        free=True,
        build=_build_screwdriver,
        radius=lambda s: max(s["handle_length_m"], s["shaft_length_m"]),
    ),
    "pan": ObjectType(
        defaults={
            "head_radius_m": 0.085,
            "head_height_m": 0.035,
            "wall_m": 0.006,
            "handle_length_m": 0.13,
            "handle_width_m": 0.024,
            "handle_thickness_m": 0.012,
        },
        parts=("head", "handle"),
        colors={"head": (0.2, 0.22, 0.25), "handle": (0.45, 0.28, 0.12)},
        free=True,
        build=_build_pan,
        radius=lambda s: (s["head_radius_m"] + s["handle_length_m"]) * 0.62,
    ),
    "toy_block": ObjectType(
        defaults={"size_x_m": 0.06, "size_y_m": 0.06, "size_z_m": 0.05, "stud_radius_m": 0.009},
        parts=("body", "stud"),
        colors={"body": (0.15, 0.45, 0.85), "stud": (0.15, 0.45, 0.85)},
        free=True,
        build=_build_toy_block,
        radius=lambda s: math.hypot(s["size_x_m"], s["size_y_m"]) / 2,
    ),
    "cabinet": ObjectType(
        defaults={
            "width_m": 0.30,
            "depth_m": 0.26,
            "height_m": 0.16,
            "wall_m": 0.012,
            "drawer_travel_m": 0.18,
            "handle_length_m": 0.10,
            "handle_thickness_m": 0.012,
            "handle_offset_m": 0.035,
        },
        parts=("frame", "drawer", "front", "handle"),
        colors={
            "frame": (0.82, 0.78, 0.7),
            "drawer": (0.75, 0.7, 0.6),
            "front": (0.35, 0.55, 0.35),
            "handle": (0.15, 0.15, 0.15),
        },
        free=False,
        build=_build_cabinet,
        radius=lambda s: math.hypot(s["width_m"], s["depth_m"]) / 2,
    ),
}


def sizes_of(kind: str, size: dict[str, float]) -> dict[str, float]:
    """The type's default sizes overridden by ``size``."""
    return {**OBJECT_TYPES[kind].defaults, **size}


def footprint_radius_m(kind: str, size: dict[str, float]) -> float:
    """Radius of a circle around the object's footprint, for non-overlapping placement [m]."""
    return OBJECT_TYPES[kind].radius(sizes_of(kind, size))


def parse_geom_name(name: str) -> tuple[str, str] | None:
    """``(object, part)`` of a library geom name, or None for other geoms."""
    bits = name.split(GEOM_SEP)
    return (bits[0], bits[1]) if len(bits) == 3 else None
