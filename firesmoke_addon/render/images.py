"""Image helpers with numpy only: exposure and sRGB encoding, error measures, PNG files."""

from __future__ import annotations

import struct
import zlib

import numpy as np

from ..optics.colour import LUMINANCE_WEIGHTS

# The sRGB transfer function (IEC 61966-2-1): linear below the toe, a power above it.
SRGB_TOE = 0.0031308
SRGB_SLOPE = 12.92
SRGB_SCALE, SRGB_OFFSET, SRGB_GAMMA = 1.055, 0.055, 2.4


def to_srgb8(linear_rgb: np.ndarray, exposure: float = 1.0) -> np.ndarray:
    """Linear RGB (W/(m2 sr)) times `exposure`, clipped, sRGB-encoded to 0..255 floats."""
    x = np.clip(np.asarray(linear_rgb, dtype=np.float64)[..., :3] * exposure, 0.0, 1.0)
    srgb = np.where(x <= SRGB_TOE, SRGB_SLOPE * x, SRGB_SCALE * np.power(x, 1 / SRGB_GAMMA) - SRGB_OFFSET)
    return srgb * 255.0


def srgb8_slope(linear_rgb: np.ndarray, exposure: float = 1.0) -> np.ndarray:
    """The derivative of to_srgb8 with respect to the linear value (0..255 per W/(m2 sr)),
    per pixel and channel: how a small change of the linear image shows in 8-bit sRGB (0
    where the exposure clips)."""
    x = np.asarray(linear_rgb, dtype=np.float64)[..., :3] * exposure
    power = SRGB_SCALE / SRGB_GAMMA * np.power(np.clip(x, SRGB_TOE, 1.0), 1 / SRGB_GAMMA - 1)
    return np.where(x <= SRGB_TOE, SRGB_SLOPE, np.where(x < 1.0, power, 0.0)) * 255.0 * exposure


def rms_255(image: np.ndarray, reference: np.ndarray, exposure: float) -> float:
    """RMS difference in 0-255 sRGB per channel, averaged (the thesis's measure)."""
    return float(np.sqrt(np.mean((to_srgb8(image, exposure) - to_srgb8(reference, exposure)) ** 2)))


def relative_l2(image: np.ndarray, reference: np.ndarray) -> float:
    """||image - reference|| / ||reference|| over linear RGB."""
    a = np.asarray(image, dtype=np.float64)[..., :3]
    b = np.asarray(reference, dtype=np.float64)[..., :3]
    return float(np.linalg.norm(a - b) / max(np.linalg.norm(b), 1e-300))


def auto_exposure(reference: np.ndarray, percentile: float = 99.5) -> float:
    """The exposure that maps the given percentile of the reference's luminance to 1."""
    lum = np.asarray(reference, dtype=np.float64)[..., :3] @ LUMINANCE_WEIGHTS
    level = np.percentile(lum, percentile)
    return 1.0 / level if level > 0 else 1.0


def write_png(path: str, srgb_255: np.ndarray) -> str:
    """An 8-bit RGB PNG from an (H, W, 3) array of 0..255 values."""
    data = np.clip(np.rint(srgb_255), 0, 255).astype(np.uint8)
    height, width = data.shape[:2]
    raw = b"".join(b"\x00" + data[row].tobytes() for row in range(height))

    def chunk(tag: bytes, payload: bytes) -> bytes:
        return struct.pack(">I", len(payload)) + tag + payload + struct.pack(">I", zlib.crc32(tag + payload))

    png = (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0))
           + chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b""))
    with open(path, "wb") as fh:
        fh.write(png)
    return path


def read_multilayer_exr(path: str) -> dict[str, np.ndarray]:
    """Every pass of a multilayer EXR Blender wrote, as {pass name: (H, W, C) float array,
    top row first}, read with the OpenImageIO module of Blender / the bpy wheel (Blender's
    images API gives only one pass's pixels). Blender 5 writes one EXR part per pass."""
    from .vdb import import_openvdb

    import_openvdb()  # puts the wheel's own site-packages (with OpenImageIO) on sys.path
    import OpenImageIO as oiio

    image = oiio.ImageInput.open(path)
    if image is None:
        raise OSError(f"{path}: cannot open as an EXR ({oiio.geterror()})")
    passes: dict[str, dict[str, np.ndarray]] = {}
    part = 0
    try:
        while part == 0 or image.seek_subimage(part, 0):
            spec = image.spec()
            pixels = image.read_image(part, 0, 0, spec.nchannels, "float")
            for index, channel in enumerate(spec.channelnames):
                _layer, name, component = channel.split(".")
                passes.setdefault(name, {})[component] = pixels[..., index]
            part += 1
    finally:
        image.close()
    order = {"R": 0, "G": 1, "B": 2, "A": 3, "Z": 0, "V": 0, "X": 0, "Y": 1}
    return {name: np.stack([c for _, c in sorted(comps.items(), key=lambda kv: order.get(kv[0], 9))], axis=-1)
            for name, comps in passes.items()}
