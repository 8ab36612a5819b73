"""Synthetic calibration campaigns from a known gun: scans and videos as a scanner and a camera would see them.

The deposit of one burst is the spray model of ``paintcam.plan.spray`` (a Gaussian truncated at ``k`` sigma,
optionally elliptical) times the burst's duration, with droplet graininess and non-adhesion spots
(paper Fig. 5). The scanner adds paper texture, uneven lighting, sensor noise, a gamma encoding and 8-bit
quantisation. The camera saturates softly at ``saturation`` intensity (the paper's camera near 0.45).
Flow bursts (optional) are scans at one distance whose rate is the gun's times a linear regulator's
``q(c) = (c - zero_command) / (1 - zero_command)``, the pattern unchanged; the ordinary scans are at
command 1.0.

Run ``python -m paintcam.calibrate.synth OUT [--setting demo|elliptic] [--seed N] [--noise F]
[--flow 0.2,0.35,0.5,0.75,1]`` to write a campaign (images, videos, ``manifest.toml`` and ``truth.toml``)
into ``OUT``.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np
from scipy import ndimage

__all__ = ["SETTINGS", "Conditions", "Gun", "Regulator", "Setting", "camera", "geometry_grid", "render_scan",
           "render_video", "write_campaign"]


@dataclass(frozen=True)
class Gun:
    """The truth: cone, flow law, truncation and shape of the spray (same meaning as a SprayProfile)."""

    sigma_at_0_mm: float = 1.2
    slope: float = 0.09
    law: str = "constant_peak"
    peak_rate_per_s: float = 0.25
    reference_standoff_mm: float = 100.0
    truncation_sigma: float = 2.0
    ellipticity: float = 0.0        # 1 - minor / major axis; sigma_mm is their geometric mean
    axis_angle_deg: float = 0.0     # major axis, counter-clockwise from +X, +Y up
    saturation: float = 0.45        # the camera's intensity ceiling

    def sigma_mm(self, d: float) -> float:
        return self.sigma_at_0_mm + self.slope * d

    def peak_rate_per_s_at(self, d: float) -> float:
        if self.law == "constant_peak":
            return self.peak_rate_per_s
        return self.peak_rate_per_s * (self.sigma_mm(self.reference_standoff_mm) / self.sigma_mm(d)) ** 2

    def axes_mm(self, d: float) -> tuple[float, float]:
        """(major, minor) sigma at standoff ``d``."""
        s, q = self.sigma_mm(d), math.sqrt(1.0 - self.ellipticity)
        return s / q, s * q

    def rate_map(self, d: float, dx_mm: np.ndarray, dy_mm: np.ndarray) -> np.ndarray:
        """Deposition rate (intensity / s) at offsets ``dx_mm`` (+X right), ``dy_mm`` (+Y up) from the axis."""
        a, b = self.axes_mm(d)
        th = math.radians(self.axis_angle_deg)
        u = dx_mm * math.cos(th) + dy_mm * math.sin(th)
        v = -dx_mm * math.sin(th) + dy_mm * math.cos(th)
        q = (u / a) ** 2 + (v / b) ** 2
        rate = self.peak_rate_per_s_at(d) * np.exp(-0.5 * q)
        rate[q > self.truncation_sigma**2] = 0.0
        return rate


@dataclass(frozen=True)
class Regulator:
    """The truth of a linear flow regulator: rate fraction ``q(c) = (c - zero_command) / (1 - zero_command)``."""

    zero_command: float = 0.08
    lag_s: float = 0.05             # its dead time (a data sheet's figure: steady bursts do not show it)

    def rate(self, command: float) -> float:
        return (command - self.zero_command) / (1.0 - self.zero_command)


@dataclass(frozen=True)
class Conditions:
    """How the paper, the scanner and the camera spoil the measurement. ``scaled(f)`` multiplies the noises."""

    noise: float = 0.004          # sensor noise, std as a fraction of full scale
    texture: float = 0.008        # paper texture, relative std of the paper's reflectance
    texture_mm: float = 0.3       # its correlation length
    speckle: float = 0.03         # droplet graininess, relative std of the deposit
    speckle_mm: float = 0.25
    spots: int = 4                # non-adhesion spots per burst (and in the video)
    lighting: float = 0.03        # paper white falls by this fraction from the centre to the corners
    paper_white: float = 0.92     # bare paper's gray, fraction of full scale
    gamma: float = 2.2            # the scanner stores linear ** (1 / gamma)
    camera_noise: float = 0.006

    def scaled(self, f: float) -> Conditions:
        return replace(self, noise=self.noise * f, texture=self.texture * f, speckle=self.speckle * f,
                       camera_noise=self.camera_noise * f, spots=round(self.spots * f))


def _smooth_noise(rng: np.random.Generator, shape: tuple[int, ...], corr_px: float) -> np.ndarray:
    """Unit-std noise correlated over ``corr_px`` pixels."""
    n = rng.standard_normal(shape)
    if corr_px > 0.3:
        n = ndimage.gaussian_filter(n, corr_px)
        n /= n.std() or 1.0
    return n


def _offsets_mm(shape: tuple[int, int], px_per_mm: float, centre_px: tuple[float, float], sub: int = 2):
    """(dx, dy) in mm of every sub-pixel sample from ``centre_px`` = (col, row); +Y up."""
    h, w = shape
    step = (np.arange(sub) + 0.5) / sub
    cols = (np.arange(w)[:, None] + step[None, :]).ravel()
    rows = (np.arange(h)[:, None] + step[None, :]).ravel()
    dx = (cols[None, :] - centre_px[0]) / px_per_mm
    dy = -(rows[:, None] - centre_px[1]) / px_per_mm
    return dx, dy


def _binned(a: np.ndarray, sub: int) -> np.ndarray:
    h, w = a.shape[0] // sub, a.shape[1] // sub
    return a.reshape(h, sub, w, sub).mean(axis=(1, 3))


def _spots(rng: np.random.Generator, shape: tuple[int, int], px_per_mm: float, centres_px, radius_mm: float,
           count: int) -> np.ndarray:
    """Factor on the deposit: 0.1 inside small non-adhesion spots near the burst centres, 1 elsewhere."""
    factor = np.ones(shape)
    rows, cols = np.mgrid[0:shape[0], 0:shape[1]]
    for cx, cy in centres_px:
        for _ in range(count):
            r = radius_mm * px_per_mm * math.sqrt(rng.uniform(0, 1))
            a = rng.uniform(0, 2 * math.pi)
            sx, sy = cx + r * math.cos(a), cy + r * math.sin(a)
            rad = rng.uniform(0.4, 1.2) * px_per_mm
            factor[(cols + 0.5 - sx) ** 2 + (rows + 0.5 - sy) ** 2 <= rad * rad] = 0.1
    return factor


def _deposit(gun: Gun, d: float, shape: tuple[int, int], px_per_mm: float, centres_px) -> np.ndarray:
    """Rate map (intensity / s) of bursts at ``centres_px``, pixel-averaged over 2 x 2 sub-samples."""
    total = np.zeros(shape)
    for c in centres_px:
        dx, dy = _offsets_mm(shape, px_per_mm, c)
        total += _binned(gun.rate_map(d, dx, dy), 2)
    return total


def _to_gray8(linear: np.ndarray, gamma: float, noise: float, rng: np.random.Generator) -> np.ndarray:
    encoded = np.clip(linear, 0.0, 1.0) ** (1.0 / gamma) + noise * rng.standard_normal(linear.shape)
    return np.clip(np.round(encoded * 255.0), 0, 255).astype(np.uint8)


def render_scan(gun: Gun, distance_mm: float, duration_s: float, px_per_mm: float, shape: tuple[int, int],
                centres_px, cond: Conditions, rng: np.random.Generator) -> np.ndarray:
    """One scanned sheet (8-bit gray, row 0 = top) with a burst of ``duration_s`` at each (col, row) centre."""
    sigma = gun.sigma_mm(distance_mm)
    deposit = duration_s * _deposit(gun, distance_mm, shape, px_per_mm, centres_px)
    deposit *= 1.0 + cond.speckle * _smooth_noise(rng, shape, cond.speckle_mm * px_per_mm)
    deposit *= _spots(rng, shape, px_per_mm, centres_px, 1.5 * sigma, cond.spots)
    intensity = np.clip(deposit, 0.0, 1.0)
    h, w = shape
    rows, cols = np.mgrid[0:h, 0:w]
    r2 = ((cols - w / 2) ** 2 + (rows - h / 2) ** 2) / ((w / 2) ** 2 + (h / 2) ** 2)
    white = cond.paper_white ** cond.gamma * (1.0 - cond.lighting * r2)
    paper = white * (1.0 + cond.texture * _smooth_noise(rng, shape, cond.texture_mm * px_per_mm))
    return _to_gray8(paper * (1.0 - intensity), cond.gamma, cond.noise, rng)


def camera(intensity: np.ndarray, saturation: float, knee: float = 4.0) -> np.ndarray:
    """The camera's reading of a true intensity: linear at first, then a soft ceiling at ``saturation``."""
    u = np.maximum(intensity, 0.0) / saturation
    return saturation * (1.0 - np.exp(-(u**knee))) ** (1.0 / knee)


def render_video(gun: Gun, distance_mm: float, fps: float, px_per_mm: float, size_px: int, n_frames: int,
                 start_s: float, cond: Conditions, rng: np.random.Generator,
                 stop_s: float | None = None) -> np.ndarray:
    """Frames (n, size, size) uint8 of a burst that starts at ``start_s`` (and stops at ``stop_s``)."""
    shape = (size_px, size_px)
    centre = (size_px / 2 + 0.3, size_px / 2 - 0.2)
    rate = _deposit(gun, distance_mm, shape, px_per_mm, [centre])
    rate *= _spots(rng, shape, px_per_mm, [centre], 1.5 * gun.sigma_mm(distance_mm), cond.spots)
    rows, cols = np.mgrid[0:size_px, 0:size_px]
    light = 0.85 * (1.0 - 0.05 * ((cols - size_px / 2) ** 2 + (rows - size_px / 2) ** 2) / (size_px**2 / 2))
    paper = light * (1.0 + 0.5 * cond.texture * _smooth_noise(rng, shape, cond.texture_mm * px_per_mm))
    frames = np.empty((n_frames, *shape), np.uint8)
    for i in range(n_frames):
        t = i / fps
        on = max(0.0, min(t, stop_s if stop_s is not None else t) - start_s)
        seen = camera(rate * on, gun.saturation)
        frames[i] = _to_gray8(paper * (1.0 - seen), 1.0, cond.camera_noise, rng)
    return frames


def write_video(path: Path, frames: np.ndarray, fps: float) -> None:
    """Frames (n, h, w) uint8 -> a video OpenCV reads back: Motion-JPEG in .avi, MPEG-4 part 2 in .mp4."""
    fourcc = "mp4v" if path.suffix == ".mp4" else "MJPG"
    code = cv2.VideoWriter_fourcc(*fourcc)  # type: ignore[attr-defined]
    writer = cv2.VideoWriter(str(path), code, fps, frames.shape[2:0:-1], isColor=False)
    if not writer.isOpened():
        raise OSError(f"OpenCV cannot write {path}")
    for f in frames:
        writer.write(f)
    writer.release()


@dataclass(frozen=True)
class Setting:
    """A campaign: the gun, the conditions, and what was measured."""

    name: str
    gun: Gun
    cond: Conditions = field(default_factory=Conditions)
    distances_mm: tuple[float, ...] = (40.0, 80.0, 140.0, 200.0)
    px_per_mm: tuple[float, ...] = (2.0, 1.0, 1.0, 1.0)
    bursts: int = 2
    peak_intensity: float = 0.35    # the durations aim at this peak intensity on the scans
    video_distances_mm: tuple[float, ...] = (200.0,)
    video_fps: float = 8.0
    video_frames: int = 56
    video_px: int = 128
    video_start_s: float = 0.5
    video_ext: str = ".avi"
    flow_commands: tuple[float, ...] = ()   # flow bursts at these regulator commands (none: no [[flow]])
    flow_distance_mm: float = 100.0
    flow_px_per_mm: float = 1.0
    regulator: Regulator = field(default_factory=Regulator)
    extent_sigma: float | None = None       # each burst's window reaches this many (major) sigma from its centre;
                                            # None: truncation + 2.5
    offset_sigma: tuple[float, float] = (0.0, 0.0)  # burst centres off their window's centre (+X right, +Y up)

    def duration_s(self, d: float, command: float = 1.0) -> float:
        """The burst's length (s, in steps of 0.05 s) that gives about ``peak_intensity`` at ``d`` and ``command``."""
        rate = self.gun.peak_rate_per_s_at(d) * self.regulator.rate(command)
        return round(self.peak_intensity / rate / 0.05) * 0.05


SETTINGS = {
    # like the paper: round, 2-sigma truncated, the same peak rate at every standoff
    "demo": Setting("demo", Gun()),
    # very different: 3-sigma truncation, an elliptical spray (tilted gun), constant total flow
    "elliptic": Setting("elliptic", Gun(sigma_at_0_mm=2.0, slope=0.06, law="constant_flow", peak_rate_per_s=0.3,
                                        truncation_sigma=3.0, ellipticity=0.3, axis_angle_deg=35.0),
                        distances_mm=(60.0, 110.0, 160.0, 220.0), px_per_mm=(1.5, 1.0, 1.0, 1.0),
                        video_distances_mm=(110.0,)),
}


# the scan geometries of the grid (issue 17): px/mm, each with distances that give sigma 8-60 px and at least
# 4.8 mm (the demo's: fewer pixels, or a narrower stroke against the 6 mm spot window, are other limits), and
# each burst's window half-width in sigma
GRID_PX_PER_MM = {1.0: (80.0, 140.0, 200.0), 2.0: (40.0, 100.0, 160.0), 4.0: (40.0, 70.0, 100.0),
                  8.0: (40.0, 55.0, 70.0)}
GRID_EXTENT_SIGMA = (3.0, 4.5, 6.0, 8.0)
GRID_OFFSET_SIGMA = (0.6, -0.4)


def geometry_grid() -> list[Setting]:
    """Campaigns of the demo gun (no video) over the scan geometries: every px/mm with every window
    (``extent_sigma`` 3-8), and four two-way choices laid over those 16 as an orthogonal array, each choice
    taken in half the campaigns at each px/mm and each window: gamma 2.2 or a linear scanner, constant peak
    or constant flow, bursts centred or ``GRID_OFFSET_SIGMA`` off their window's centre, 2- or 3-sigma
    truncation (a 3-sigma burst in a +-3 sigma window paints to the sheet's edge).
    Names read ``ppm4-ext4.5-g1-flow-off-t3``."""
    demo = SETTINGS["demo"]
    out = []
    for i, (ppm, distances) in enumerate(GRID_PX_PER_MM.items()):
        for j, extent in enumerate(GRID_EXTENT_SIGMA):
            linear, flow = (i ^ j) & 1, ((i ^ j) >> 1) & 1
            off, trunc3 = (i ^ (j >> 1)) & 1, ((i >> 1) ^ j) & 1
            gun = replace(demo.gun, law="constant_flow" if flow else "constant_peak",
                          truncation_sigma=3.0 if trunc3 else 2.0)
            name = (f"ppm{ppm:g}-ext{extent:g}-g{1.0 if linear else 2.2:g}-{'flow' if flow else 'peak'}-"
                    f"{'off' if off else 'mid'}-t{gun.truncation_sigma:g}")
            out.append(replace(demo, name=name, gun=gun, cond=replace(demo.cond, gamma=1.0 if linear else 2.2),
                               distances_mm=distances, px_per_mm=(ppm,) * len(distances), video_distances_mm=(),
                               extent_sigma=extent, offset_sigma=GRID_OFFSET_SIGMA if off else (0.0, 0.0)))
    return out


def scan_layout(setting: Setting, d: float, ppm: float) -> tuple[tuple[int, int], list[tuple[float, float]]]:
    """Sheet shape (rows, cols) and burst centres (col, row) in a row, each in its own window of
    ``2 extent_sigma`` (major) sigma square, shifted by ``offset_sigma`` from the window's centre."""
    a, _ = setting.gun.axes_mm(d)
    extent = setting.extent_sigma if setting.extent_sigma is not None else setting.gun.truncation_sigma + 2.5
    half = math.ceil(extent * a * ppm)
    ox, oy = (o * a * ppm for o in setting.offset_sigma)
    shape = (2 * half, 2 * half * setting.bursts)
    centres = [((2 * k + 1) * half + 0.37 * k - 0.2 + ox, half + 0.3 - oy) for k in range(setting.bursts)]
    return shape, centres


def write_campaign(folder: str | Path, setting: Setting, seed: int = 0) -> Path:
    """Write scans, videos, ``manifest.toml`` and ``truth.toml`` into ``folder``; returns the manifest."""
    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    gun, cond = setting.gun, setting.cond
    lines = [f'name = "{setting.name}-gun"',
             f'description = "synthetic campaign \'{setting.name}\' (paintcam.calibrate.synth, seed {seed})"']
    if setting.flow_commands:
        lines.append(f"flow_lag_s = {setting.regulator.lag_s:g}")
    lines.append("")
    for d, ppm in zip(setting.distances_mm, setting.px_per_mm):
        shape, centres = scan_layout(setting, d, ppm)
        t = setting.duration_s(d)
        gray = render_scan(gun, d, t, ppm, shape, centres, cond, rng)
        name = f"scan_{d:03.0f}.png"
        cv2.imwrite(str(out / name), gray)
        lines += ["[[scan]]", f'file = "{name}"', f"distance_mm = {d:g}", f"duration_s = {t:g}",
                  f"px_per_mm = {ppm:g}", f"gamma = {cond.gamma:g}", ""]
    for d in setting.video_distances_mm:
        frames = render_video(gun, d, setting.video_fps, 1.0, setting.video_px, setting.video_frames,
                              setting.video_start_s, cond, rng)
        name = f"video_{d:03.0f}{setting.video_ext}"
        write_video(out / name, frames, setting.video_fps)
        lines += ["[[video]]", f'file = "{name}"', f"distance_mm = {d:g}", f"fps = {setting.video_fps:g}",
                  "px_per_mm = 1", ""]
    d, ppm = setting.flow_distance_mm, setting.flow_px_per_mm
    for c in setting.flow_commands:  # after the scans and videos: they stay what they are without flow
        shape, centres = scan_layout(setting, d, ppm)
        t = setting.duration_s(d, c)
        regulated = replace(gun, peak_rate_per_s=gun.peak_rate_per_s * setting.regulator.rate(c))
        gray = render_scan(regulated, d, t, ppm, shape, centres, cond, rng)
        name = f"flow_{d:03.0f}_{round(100 * c):03d}.png"
        cv2.imwrite(str(out / name), gray)
        lines += ["[[flow]]", f'file = "{name}"', f"distance_mm = {d:g}", f"duration_s = {t:g}",
                  f"px_per_mm = {ppm:g}", f"command = {c:g}", f"gamma = {cond.gamma:g}", ""]
    (out / "manifest.toml").write_text("\n".join(lines), encoding="utf-8")
    truth = [f"# the known gun behind this campaign ({setting.name}, seed {seed})"]
    truth += [f"{k} = {v!r}".replace("'", '"') for k, v in vars(gun).items()]
    if setting.flow_commands:
        reg = setting.regulator
        truth += ["", "[flow]  # the regulator behind the [[flow]] bursts (the [[scan]] sheets are at command 1.0)",
                  'law = "linear"', f"zero_command = {reg.zero_command!r}", f"lag_s = {reg.lag_s!r}",
                  f"min_command = {min(setting.flow_commands)!r}", f"distance_mm = {d!r}",
                  f"commands = [{', '.join(repr(c) for c in setting.flow_commands)}]"]
    (out / "truth.toml").write_text("\n".join(truth) + "\n", encoding="utf-8")
    return out / "manifest.toml"


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out", type=Path, help="folder to write")
    ap.add_argument("--setting", choices=sorted(SETTINGS), default="demo")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--noise", type=float, default=1.0, help="multiply every noise by this (1 = realistic)")
    ap.add_argument("--flow", type=lambda text: tuple(float(c) for c in text.split(",")), default=(),
                    help="also flow bursts at these regulator commands, e.g. 0.2,0.35,0.5,0.75,1")
    args = ap.parse_args(argv)
    s = SETTINGS[args.setting]
    manifest = write_campaign(args.out, replace(s, cond=s.cond.scaled(args.noise), flow_commands=args.flow),
                              args.seed)
    print(manifest)


if __name__ == "__main__":
    main()
