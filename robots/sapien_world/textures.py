"""Procedural textures (numpy + OpenCV) for the simulated scenes: bark, foliage, grass, facades, metal, wood.

Each function returns an (H, W, 3) uint8 RGB image drawn from `rng`, so a scene is reproducible from a seed.
"""

from __future__ import annotations

import cv2
import numpy as np


def value_noise(h: int, w: int, rng: np.random.Generator, scales: tuple[int, ...] = (4, 16, 64)) -> np.ndarray:
    """Multi-octave value noise in [0, 1]: random grids of each scale, resized smoothly and summed."""
    out = np.zeros((h, w), np.float32)
    total = 0.0
    for k, cells in enumerate(scales):
        grid = rng.random((max(2, cells * h // max(h, w)), max(2, cells * w // max(h, w)))).astype(np.float32)
        weight = 0.5**k
        out += weight * cv2.resize(grid, (w, h), interpolation=cv2.INTER_CUBIC)
        total += weight
    out /= total
    return np.clip((out - out.min()) / max(float(np.ptp(out)), 1e-6), 0, 1)


def _tint(base: np.ndarray, shade: np.ndarray, spread: float) -> np.ndarray:
    rgb = base[None, None, :] * (1.0 - spread + 2.0 * spread * shade[..., None])
    return np.clip(rgb, 0, 255).astype(np.uint8)


def bark(rng: np.random.Generator, h: int = 256, w: int = 64) -> np.ndarray:
    streaks = cv2.resize(rng.random((h // 16, w)).astype(np.float32), (w, h), interpolation=cv2.INTER_CUBIC)
    shade = 0.6 * streaks + 0.4 * value_noise(h, w, rng)
    cracks = (cv2.resize(rng.random((h // 24, w // 3)).astype(np.float32), (w, h)) < 0.18).astype(np.float32)
    base = np.array([95, 70, 50]) * rng.uniform(0.7, 1.25)
    img = _tint(base, shade, 0.45).astype(np.float32) * (1.0 - 0.5 * cracks[..., None])
    return img.astype(np.uint8)


def foliage(rng: np.random.Generator, size: int = 128, autumn: float = 0.0) -> np.ndarray:
    green = np.array([55, 105, 40]) * rng.uniform(0.6, 1.3) + rng.uniform(-12, 12, 3)
    fall = np.array([180, 110, 35]) * rng.uniform(0.8, 1.1)
    base = (1 - autumn) * green + autumn * fall
    leaves = value_noise(size, size, rng, scales=(8, 32, 96))
    gaps = value_noise(size, size, rng, scales=(24, 64)) < 0.22
    img = _tint(base, leaves, 0.5)
    img[gaps] = (img[gaps] * 0.35).astype(np.uint8)
    return img


def grass(rng: np.random.Generator, size: int = 512, leaves: float = 0.0) -> np.ndarray:
    base = np.array([85, 120, 55]) * rng.uniform(0.7, 1.25) + rng.uniform(-15, 15, 3)
    img = _tint(base, value_noise(size, size, rng, scales=(4, 32, 128)), 0.35)
    dirt = value_noise(size, size, rng, scales=(3, 12)) > rng.uniform(0.7, 1.0)  # bare patches and paths
    img[dirt] = _tint(np.array([125, 105, 80]) * rng.uniform(0.8, 1.2), value_noise(size, size, rng), 0.2)[dirt]
    if leaves > 0:  # fallen leaves: small coloured blobs on the lawn
        n = int(leaves * 1600)
        for _ in range(n):
            c = (int(rng.uniform(150, 220)), int(rng.uniform(60, 140)), int(rng.uniform(10, 50)))
            center = (int(rng.integers(0, size)), int(rng.integers(0, size)))
            axes = (int(rng.integers(2, 5)), int(rng.integers(1, 3)))
            cv2.ellipse(img, center, axes, float(rng.uniform(0, 180)), 0, 360, c, -1)
    return img


def facade(rng: np.random.Generator, floors: int, bays: int) -> np.ndarray:
    """A wall, often plain (smooth render or concrete) and with windows on only some bays."""
    h, w = 48 * floors, 48 * bays
    walls = [np.array([150, 70, 55]), np.array([170, 165, 155]), np.array([200, 185, 150]), np.array([120, 130, 125])]
    wall = walls[int(rng.integers(0, len(walls)))]
    img = _tint(wall * rng.uniform(0.75, 1.2), value_noise(h, w, rng), float(rng.uniform(0.03, 0.15)))
    if rng.random() < 0.3:  # brick courses
        img[::6] = (img[::6] * 0.8).astype(np.uint8)
    glass = np.array([60, 75, 95]) * rng.uniform(0.6, 1.3)
    window_share = float(rng.choice([0.0, 0.3, 0.7, 1.0]))
    for f in range(floors):
        for b in range(bays):
            if rng.random() >= window_share:
                continue
            y0, x0 = f * 48 + 12, b * 48 + 12
            shade = rng.uniform(0.7, 1.3)
            img[y0 : y0 + 26, x0 : x0 + 22] = np.clip(glass * shade, 0, 255).astype(np.uint8)
            img[y0 + 12 : y0 + 14, x0 : x0 + 22] = 200
    return img


def metal(rng: np.random.Generator, h: int = 256, w: int = 32) -> np.ndarray:
    base = np.array([110, 112, 115]) * rng.uniform(0.6, 1.3)
    return _tint(base, value_noise(h, w, rng, scales=(2, 8)), 0.2)


def wood(rng: np.random.Generator, h: int = 128, w: int = 32, painted: bool = False) -> np.ndarray:
    base = np.array([230, 230, 225]) if painted else np.array([140, 100, 65]) * rng.uniform(0.8, 1.2)
    grain = cv2.resize(rng.random((h // 4, w // 8 + 1)).astype(np.float32), (w, h), interpolation=cv2.INTER_CUBIC)
    return _tint(base, grain, 0.12 if painted else 0.3)


# -- object surfaces (the grasping datasets) ----------------------------------------------------------
OBJECT_TEXTURES = ("label", "stripes", "wood", "noise", "marks", "plain")
_GLYPHS = "ABCDEFGHIJKLMNOPRSTUVWXYZ0123456789"


def _colour(rng: np.random.Generator, light: bool | None = None) -> np.ndarray:
    """A saturated or pale RGB colour (0-255): what household packaging and plastics are made of."""
    hsv = np.array([[[rng.uniform(0, 180), rng.uniform(0.35, 1.0) * 255, rng.uniform(0.35, 1.0) * 255]]], np.float32)
    if light:
        hsv[..., 1:] = (rng.uniform(0.0, 0.25) * 255, rng.uniform(0.85, 1.0) * 255)
    return cv2.cvtColor(hsv.astype(np.uint8), cv2.COLOR_HSV2RGB)[0, 0].astype(float)


def _text_marks(img: np.ndarray, rng: np.random.Generator, box: tuple[int, int, int, int], ink: np.ndarray) -> None:
    """Rows of random capitals in `box` (x0, y0, x1, y1): text-like printing."""
    x0, y0, x1, y1 = box
    scale = float(rng.uniform(0.4, 1.2))
    step = int(28 * scale) + 4
    for y in range(y0 + step, y1, step):
        word = "".join(rng.choice(list(_GLYPHS), int(rng.integers(3, 12))))
        cv2.putText(img, word, (x0 + int(rng.integers(0, 12)), y), cv2.FONT_HERSHEY_SIMPLEX, scale,
                    tuple(int(c) for c in ink), max(1, int(2 * scale)), cv2.LINE_AA)  # fmt: skip
        if rng.random() < 0.3:
            break


def object_texture(kind: str, rng: np.random.Generator, size: int = 256) -> np.ndarray:
    """An object's base-colour map (size x size x 3, uint8 RGB) of one of OBJECT_TEXTURES: a printed label
    band with text-like marks, stripes, wood grain, mottled noise, marks on a plain ground, or plain (half of
    them white or pale: the hard cases of sec. 2.8, kept on purpose)."""
    if kind not in OBJECT_TEXTURES:
        raise ValueError(f"unknown object texture {kind!r}")
    ground = _colour(rng, light=kind == "plain" and rng.random() < 0.5)  # one object in ten or so is pale
    img = _tint(ground, value_noise(size, size, rng, scales=(4, 32)), 0.04 if kind == "plain" else 0.08)
    if kind == "label":  # a band round the middle, a second colour, lettering
        top, bottom = int(size * rng.uniform(0.2, 0.4)), int(size * rng.uniform(0.6, 0.85))
        img[top:bottom] = _colour(rng).astype(np.uint8)
        if rng.random() < 0.6:
            cv2.rectangle(img, (int(size * rng.uniform(0.05, 0.4)), top + 6), (int(size * rng.uniform(0.6, 0.95)),
                          bottom - 6), tuple(int(c) for c in _colour(rng)), -1)  # fmt: skip
        _text_marks(img, rng, (8, top, size - 8, bottom), _colour(rng, light=rng.random() < 0.5))
    elif kind == "stripes":
        period = int(rng.integers(12, 48))
        band = (np.arange(size) % period) < period * rng.uniform(0.3, 0.7)
        other = _colour(rng).astype(np.uint8)
        if rng.random() < 0.5:
            img[band] = other
        else:
            img[:, band] = other
    elif kind == "wood":
        img = wood(rng, size, size)
        img = cv2.resize(img, (size, size))
    elif kind == "noise":
        img = _tint(ground, value_noise(size, size, rng, scales=(8, 32, 96)), 0.35)
    elif kind == "marks":
        for _ in range(int(rng.integers(3, 10))):
            centre = (int(rng.integers(0, size)), int(rng.integers(0, size)))
            colour = tuple(int(c) for c in _colour(rng))
            if rng.random() < 0.5:
                cv2.circle(img, centre, int(rng.integers(6, 40)), colour, -1, cv2.LINE_AA)
            else:
                cv2.line(img, centre, (int(rng.integers(0, size)), int(rng.integers(0, size))), colour,
                         int(rng.integers(2, 8)), cv2.LINE_AA)  # fmt: skip
        if rng.random() < 0.5:
            _text_marks(img, rng, (8, 8, size - 8, size - 8), _colour(rng))
    return np.ascontiguousarray(img)


def vary(texture: np.ndarray, rng: np.random.Generator, hue_deg: float = 12.0) -> np.ndarray:
    """The same texture under a per-image change: hue turned by up to `hue_deg`, saturation and value
    scaled by up to 15% (a different print run, a different light)."""
    hsv = cv2.cvtColor(texture, cv2.COLOR_RGB2HSV).astype(np.float32)
    hsv[..., 0] = (hsv[..., 0] + rng.uniform(-hue_deg, hue_deg) / 2) % 180
    hsv[..., 1] *= rng.uniform(0.85, 1.15)
    hsv[..., 2] *= rng.uniform(0.85, 1.1)
    return cv2.cvtColor(np.clip(hsv, 0, 255).astype(np.uint8), cv2.COLOR_HSV2RGB)


def table_top(rng: np.random.Generator, size: int = 512) -> np.ndarray:
    """A table's surface: mostly white or pale laminate (Cornell's backgrounds are white), sometimes pale
    wood or a light grey board, with faint mottling."""
    kind = rng.choice(["white", "white", "white", "grey", "wood"])
    if kind == "wood":
        img = cv2.resize(wood(rng, 64, 32), (size, size), interpolation=cv2.INTER_CUBIC).astype(np.float32)
        img = 0.2 * img + 0.8 * np.array([246, 240, 228])  # a pale, limed wood
        return np.clip(img, 0, 255).astype(np.uint8)
    base = np.array([236, 236, 230]) if kind == "white" else np.array([200, 200, 196])
    base = base * rng.uniform(0.95, 1.02) + rng.uniform(-4, 4, 3)
    return _tint(base, value_noise(size, size, rng, scales=(4, 16, 64)), 0.03)
