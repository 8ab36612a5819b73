"""``report.html``: one self-contained page of a job folder's figures and pictures, for a person to read.

**In.** A job folder (DESIGN.md §4): ``report.json`` and the PNG pictures paintcam writes beside it.
**Out.** ``report.html`` in that folder, written atomically: every picture inlined as a ``data:`` URI
(downscaled to :data:`MAX_WIDTH_PX` wide at most, re-encoded as PNG), its CSS and script inline, nothing
fetched from anywhere (its Content-Security-Policy forbids it). Figures keep the report's units (mm, s, mm/s;
intensity 0..1); every string from ``report.json`` is escaped.

Every section in :data:`SECTION_IDS` is always there, with its heading: one whose inputs the job lacks (no
programs, no ``front.png``, no dry run) says so in one line, and which command makes them.
:func:`missing_sections` names the sections a page lacks.
"""

from __future__ import annotations

import base64
import html
import json
import math
import re
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from html.parser import HTMLParser
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ..base import InputError, atomic_write_bytes

__all__ = ["MAX_WIDTH_PX", "SECTION_IDS", "missing_sections", "render_report_html", "write_report_html"]

SECTION_IDS = ("summary", "canvases", "timelapse", "paths", "front", "closed-loop", "programs", "cell")
MAX_WIDTH_PX = 1000        # wider pictures are shrunk to this (INTER_AREA) before they are inlined
FINDINGS_SHOWN = 20        # the cell's findings listed, at most
_PNG_LEVEL = 6             # zlib level: 9 is 3 % smaller and six times slower


class _Html(str):
    """Markup that is already safe (built here, every report string in it escaped): put in as it is. Plain
    text added to it, on either side, is escaped."""

    __slots__ = ()

    def __add__(self, other: str) -> _Html:
        return _Html(str.__add__(str(self), str(_e(other))))

    def __radd__(self, other: str) -> _Html:
        return _Html(str.__add__(str(_e(other)), str(self)))


def _e(value: Any) -> str:
    return value if isinstance(value, _Html) else html.escape(str(value), quote=True)


def _join(parts: Iterable[str]) -> _Html:
    return _Html("".join(_e(p) for p in parts))


def _tag(name: str, body: Any = "", **attrs: Any) -> _Html:
    """``<name attrs>body</name>``; attribute values are escaped, ``class_`` is ``class``, None drops one."""
    text = "".join(f' {k.rstrip("_").replace("_", "-")}="{_e(v)}"' for k, v in attrs.items() if v is not None)
    return _Html(f"<{name}{text}>{_e(body)}</{name}>")


def _dict(value: Any) -> dict:
    return value if isinstance(value, dict) else {}


def _list(value: Any) -> list:
    return value if isinstance(value, list) else []


def _is_num(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _num(value: Any, spec: str = ",.1f", unit: str = "") -> str:
    """``value`` formatted with its unit, or a dash where the report has no number."""
    if not _is_num(value):
        return "—"
    try:
        text = f"{value:{spec}}"
    except ValueError:   # a count that came as a float ("d" formats ints only)
        text = f"{value:,g}"
    return text + (f" {unit}" if unit else "")


def _pct(fraction: Any, spec: str = ".2f") -> str:
    return _num(100.0 * fraction, spec, "%") if _is_num(fraction) else "—"


def _hms(seconds: Any) -> str:
    """``2:23:16 (8,596.5 s)``: h:mm:ss, then the seconds."""
    if not _is_num(seconds):
        return "—"
    whole = round(abs(seconds))
    sign = "-" if seconds < 0 else ""
    return f"{sign}{whole // 3600}:{whole % 3600 // 60:02d}:{whole % 60:02d} ({seconds:,.1f} s)"


def _mm_list(values: Iterable[Any]) -> str:
    shown = [f"{v:g}" for v in values if _is_num(v)]
    return " / ".join(shown) + " mm" if shown else "—"


def _note(what: str, command: str | None = None) -> _Html:
    """The one line that stands for what a job does not have."""
    tail = f" ({command})" if command else ""
    return _tag("p", f"not in this job: {what}{tail}", class_="note missing")


def _table(head: Sequence[Any], rows: Iterable[Sequence[Any]], numeric: Iterable[int] = (),
           row_class: Callable[[int], str | None] | None = None, caption: str | None = None) -> _Html:
    """A table; the columns in ``numeric`` are right-aligned."""
    right = set(numeric)
    parts = ["<table>"]
    if caption:
        parts.append(_tag("caption", caption))
    parts.append("<thead><tr>" + "".join(_tag("th", h, scope="col") for h in head) + "</tr></thead><tbody>")
    for i, row in enumerate(rows):
        cls = row_class(i) if row_class else None
        cells = "".join(_tag("td", c, class_="n" if j in right else None) for j, c in enumerate(row))
        parts.append(_tag("tr", _Html(cells), class_=cls))
    parts.append("</tbody></table>")
    return _Html("".join(parts))


def _facts(rows: Iterable[tuple[str, Any] | tuple[str, Any, str]]) -> _Html:
    """A two- or three-column table of figure, value (and where it comes from)."""
    rows = list(rows)
    sourced = any(len(r) == 3 for r in rows)
    body = []
    for r in rows:
        cells = _tag("th", r[0], scope="row") + _tag("td", r[1])
        if sourced:
            cells += _tag("td", r[2] if len(r) == 3 else "", class_="from")
        body.append(_tag("tr", _Html(cells)))
    head = "<thead><tr><th>figure</th><th>value</th><th>from</th></tr></thead>" if sourced else ""
    return _Html(f'<table class="facts">{head}<tbody>{"".join(body)}</tbody></table>')


def _items(values: Iterable[Any], empty: str = "none") -> _Html:
    values = [v for v in values if v is not None]
    if not values:
        return _tag("span", empty, class_="muted")
    return _tag("ul", _join(_tag("li", v) for v in values))


# ---------------------------------------------------------------------------------------------------------------------
# pictures


@dataclass(frozen=True)
class _Picture:
    uri: str
    width_px: int
    height_px: int


def _encode(image: np.ndarray, paint_dark: bool = False) -> tuple[np.ndarray, bool]:
    """The picture as 8 bits (16-bit scaled), paint dark if asked, opaque alpha and equal channels dropped,
    no wider than MAX_WIDTH_PX; and whether anything changed."""
    changed = False
    if image.dtype == np.uint16:
        image = np.round(image / 257.0).astype(np.uint8)
        changed = True
    elif image.dtype != np.uint8:
        image = np.clip(np.nan_to_num(image.astype(np.float64)), 0, 255).astype(np.uint8)
        changed = True
    if paint_dark:   # target.png holds intensity (1 = full paint); the other canvases show paint dark
        image = 255 - image
        changed = True
    if image.ndim == 3 and image.shape[2] == 4 and bool(np.all(image[:, :, 3] == 255)):
        image = image[:, :, :3]
        changed = True
    if image.ndim == 3 and image.shape[2] == 3 and bool(np.all(image[:, :, 0] == image[:, :, 1])) \
            and bool(np.all(image[:, :, 1] == image[:, :, 2])):
        image = image[:, :, 0]
        changed = True
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    h, w = image.shape[:2]
    if w > MAX_WIDTH_PX:
        size = (MAX_WIDTH_PX, max(1, round(h * MAX_WIDTH_PX / w)))
        image = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
        changed = True
    return np.ascontiguousarray(image), changed


def _picture(path: Path, paint_dark: bool = False) -> _Picture | str | None:
    """``path`` ready to inline; None where it is not there, a reason where it cannot be read."""
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        return None
    except OSError as exc:
        return f"{path.name} could not be read ({exc.strerror or exc})"
    image = cv2.imdecode(np.frombuffer(raw, np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None or image.size == 0:
        return f"{path.name} is not a picture OpenCV can decode"
    image, changed = _encode(image, paint_dark)
    ok, buf = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, _PNG_LEVEL])
    if not ok:
        return f"{path.name} could not be encoded again"
    data = buf.tobytes()
    if not changed and raw[:8] == b"\x89PNG\r\n\x1a\n" and len(raw) < len(data):
        data = raw
    h, w = image.shape[:2]
    return _Picture("data:image/png;base64," + base64.b64encode(data).decode("ascii"), w, h)


@dataclass(frozen=True)
class _Job:
    folder: Path
    report: dict

    def picture(self, name: str, alt: str, paint_dark: bool = False) -> _Html | str | None:
        """An ``<img>`` of the folder's ``name``; None where there is none, a reason where it is unreadable."""
        pic = _picture(self.folder / name, paint_dark)
        if pic is None or isinstance(pic, str):
            return pic
        return _Html(f'<img src="{pic.uri}" width="{pic.width_px}" height="{pic.height_px}" alt="{_e(alt)}">')

    def figure(self, name: str, caption: Any, missing: str, command: str | None = None,
               paint_dark: bool = False) -> _Html:
        """A captioned picture, or the note that the job has none (or that it is unreadable)."""
        img = self.picture(name, f"{name}: {caption}", paint_dark)
        if img is None:
            return _tag("figure", _note(missing, command), class_="absent")
        if not isinstance(img, _Html):
            return _tag("figure", _tag("p", f"unreadable: {img}", class_="note warn"), class_="absent")
        return _tag("figure", img + _tag("figcaption", _join([_tag("code", name), ": ", caption])))


def _switcher(key: str, frames: list[tuple[str, _Html]], what: str, start: int | None = None) -> _Html:
    """Frames (label, figure) one at a time behind a range slider; without a script, all of them stacked."""
    n = len(frames)
    start = n if start is None else start
    slider = (f'<label for="{key}-slider">{_e(what)}</label> '
              f'<input type="range" id="{key}-slider" min="1" max="{n}" step="1" value="{start}"> '
              f'<output for="{key}-slider" class="switch-label">{_e(frames[start - 1][0])}</output>')
    body = "".join(f'<div class="frame" data-frame="{k}" data-label="{_e(label)}">{fig}</div>'
                   for k, (label, fig) in enumerate(frames, start=1))
    return _Html(f'<div class="switcher" id="{key}">{body}<div class="controls" hidden>{slider}</div></div>')


# ---------------------------------------------------------------------------------------------------------------------
# the sections

_RUN_PLAN = "run paintcam plan"
_RUN_MOTION = "run paintcam plan without --no-motion"
_RUN_POST = "run paintcam post"
_RUN_VERIFY = "run paintcam verify"


def _layers(job: _Job) -> list[dict]:
    return [_dict(la) for la in _list(job.report.get("layers"))]


def _layer_count(job: _Job) -> int:
    n = len(_layers(job))
    if n:
        return n
    while (job.folder / f"canvas_layer{n + 1}.png").is_file():
        n += 1
    return n


def _diameter(job: _Job, k: int) -> str:
    layers = _layers(job)
    d = layers[k - 1].get("diameter_mm") if k <= len(layers) else None
    return f" ({d:g} mm)" if _is_num(d) else ""


def _summary(job: _Job) -> _Html:
    r = job.report
    c, q = _dict(r.get("canvas")), _dict(r.get("quality"))
    ex, cell = _dict(r.get("execution")), _dict(r.get("cell"))
    size = (f"{_num(c.get('width_mm'), 'g')} x {_num(c.get('height_mm'), 'g', 'mm')} at "
            f"{_num(c.get('px_per_mm'), 'g', 'px/mm')} ({_num(c.get('width_px'), 'd')} x "
            f"{_num(c.get('height_px'), 'd', 'px')})")
    mode = "flow (the spray's flow modulated)" if "flow_speeds" in r else "speed (the speed modulated)"
    rows: list[tuple[str, Any] | tuple[str, Any, str]] = [
        ("picture", r.get("image", "—"), "input"),
        ("orientation", _dict(r.get("image_orientation")).get("applied", "—"), "input (EXIF)"),
        ("canvas", size, "the plan's grid"),
        ("strategy", (f"{r.get('strategy', '—')}, solver {r.get('solver', '—')}, spray {r.get('spray', '—')}, "
                      f"mode {ex.get('modulate', mode)}"), "options"),
        ("strokes", _mm_list(la.get("diameter_mm") for la in _layers(job)), "options / schedule"),
        ("top speed", _num(r.get("vmax_mm_s"), ",g", "mm/s"), "options"),
        ("paint time", _hms(r.get("paint_time_s")), "modelled: the plan's spray time (spray model)"),
        ("travel", (f"{_num(_m(r.get('travel_length_mm')), ',.1f', 'm')}, "
                    f"{_num(r.get('travel_time_s_at_vmax'), ',.1f', 's')} at top speed"), "the plan's paths"),
        ("executed time", _hms(ex.get("time_s")),
         f"modelled: the motion model (jerk-limited) on cell {cell.get('name', '—')}" if ex else
         "not in this job (run paintcam plan without --no-motion)"),
        ("RMSE vs target", _num(q.get("rmse"), ".4f", "(intensity 0..1)"),
         "modelled: the plan's simulated canvas (preview.png) against target.png"),
        ("PSNR", _num(q.get("psnr_db"), ".2f", "dB"), "same"),
        ("SSIM", _num(q.get("ssim"), ".4f", "(0..1)"), "same"),
        ("over-paint", f"{_pct(q.get('overpaint_fraction'))} of the pixels (more than 1/255 above the target)",
         "same"),
        ("executed vs plan RMSE", _num(ex.get("rmse_vs_plan", ex.get("rmse_vs_plan_max")), ".4f",
                                       "(intensity 0..1)"),
         "modelled: the motion model's canvas (executed.png) against the plan's"),
    ]
    base = _dict(r.get("raster_baseline"))
    if base:
        rows.append(("raster baseline", (f"{_hms(base.get('paint_time_s'))}, RMSE "
                                         f"{_num(_dict(base.get('quality')).get('rmse'), '.4f')}; this plan takes "
                                         f"{_num(base.get('paint_time_ratio'), '.3f', 'x')} its paint time"),
                      "modelled: serpentine lines at the smallest stroke"))
    programs = _dict(r.get("programs"))
    if programs:
        rows.append(("program times", _join(_join([_tag("code", t), " ", _hms(_dict(p).get("time_s")), _Html("<br>")])
                                            for t, p in programs.items()),
                     "modelled: each target's controller model (see programs)"))
    if "flow_speeds" in r:
        fs = _dict(r["flow_speeds"])
        rows.append(("flow speeds", (f"acceleration {_num(fs.get('accel_mm_s2'), ',g', 'mm/s²')}, jerk "
                                     f"{_num(fs.get('jerk_mm_s3'), ',g', 'mm/s³')}, level ratio "
                                     f"{_num(fs.get('level_ratio'), 'g')}, pass time {_hms(fs.get('pass_time_s'))}"),
                      "the flow plan's settings"))
    if "stations" in r:
        rows.append(("stations", f"{len(_list(r['stations']))} (each a job folder of its own in stations/)",
                     "the wall's plan"))
    # the one figure that differs between two runs of the same job: marked, for whoever compares pages
    rows.append(("compute", _tag("span", f"{_num(r.get('compute_s'), ',.1f', 's')} in all: planning "
                                         f"{_num(r.get('plan_compute_s'), ',.1f', 's')}, motion "
                                         f"{_num(ex.get('compute_s'), ',.1f', 's')}; peak memory "
                                         f"{_num(r.get('peak_rss_mb'), ',.0f', 'MB')}", class_="timing"),
                 "measured (wall clock)"))
    rows.append(("messages", _items(_list(r.get("messages"))), "paintcam plan"))
    return _facts(rows)


def _m(mm: Any) -> Any:
    return mm / 1000.0 if _is_num(mm) else None


def _canvases(job: _Job) -> _Html:
    n = _layer_count(job)
    target = job.figure("target.png", "the target, shown as paint (dark = paint; the file holds intensity, "
                        "16-bit, 1 = full paint)", "target.png", _RUN_PLAN, paint_dark=True)
    frames = []
    for k in range(1, n + 1):
        label = f"after layer {k} of {n}{_diameter(job, k)}"
        if k == n and (job.folder / "preview.png").is_file():   # preview.png is the canvas after the last layer
            fig = job.figure("preview.png", f"preview, the plan's simulated wall {label}", "preview.png",
                             _RUN_PLAN)
        else:
            fig = job.figure(f"canvas_layer{k}.png", f"the plan's simulated wall {label}", f"canvas_layer{k}.png",
                             _RUN_PLAN)
        frames.append((label, fig))
    if frames:
        preview = _switcher("layer", frames, "layer")
    else:
        preview = job.figure("preview.png", "preview, the plan's simulated wall", "preview.png", _RUN_PLAN)
    executed = job.figure("executed.png", "the executed canvas: the motion model's paint (modelled)",
                          "executed.png", _RUN_MOTION)
    cols = _Html(f'<div class="figures three"><div>{_tag("h3", "target")}{target}</div>'
                 f'<div>{_tag("h3", "preview (plan)")}{preview}</div>'
                 f'<div>{_tag("h3", "executed (motion)")}{executed}</div></div>')
    note = _tag("p", "All three on the same scale, as the canvas hangs on the wall (row 0 at the top). "
                     "The slider steps the preview through the canvas after each layer.", class_="muted")
    return _Html(cols + note)


_BREAKDOWN = (("spray_on_s", "spray on"), ("lines_spray_off_s", "lines, spray off"), ("link_s", "links"),
              ("approach_s", "approach"), ("retract_s", "retract"), ("travel_s", "travel"),
              ("plan_lines_s", "plan's lines"), ("dynamics_s", "dynamics"), ("total_s", "total"))


def _paths(job: _Job) -> _Html:
    layers = _layers(job)
    parts: list[str] = []
    if layers:
        head = ["layer", "stroke (mm)", "σ (mm)", "standoff (mm)", "spacing (mm)", "paths", "points", "passes",
                "spray switches", "path (m)", "paint time (h:mm:ss, s)", "speed min / median / max (mm/s)"]
        layer_rows = []
        for k, la in enumerate(layers, start=1):
            sp = _dict(la.get("speed_mm_s"))
            layer_rows.append([k, _num(la.get("diameter_mm"), "g"), _num(la.get("sigma_mm"), "g"),
                               _num(la.get("standoff_mm"), "g"), _num(la.get("spacing_mm"), ".2f"),
                               _num(la.get("paths"), ",d"), _num(la.get("points"), ",d"), _num(la.get("passes"), "d"),
                               _num(la.get("spray_switches"), ",d"), _num(_m(la.get("path_length_mm")), ",.1f"),
                               _hms(la.get("paint_time_s")),
                               " / ".join(_num(sp.get(key), ",.0f") for key in ("min", "median", "max"))])
        parts.append(_table(head, layer_rows, numeric=range(12), caption="the plan's layers"))
    else:
        parts.append(_note("layers (the plan is empty or the report lists none)", _RUN_PLAN))
    bd = _dict(_dict(job.report.get("execution")).get("breakdown"))
    if bd:
        head = ["layer"] + [f"{label} (s)" for _, label in _BREAKDOWN]
        rows: list[list[Any]] = [[k] + [_num(_dict(b).get(key), ",.1f") for key, _ in _BREAKDOWN]
                                 for k, b in enumerate(_list(bd.get("layers")), start=1)]
        if bd.get("total"):
            rows.append(["all"] + [_num(_dict(bd["total"]).get(key), ",.1f") for key, _ in _BREAKDOWN])
        parts.append(_table(head, rows, numeric=range(len(head)),
                            row_class=lambda i: "total" if i == len(rows) - 1 and bd.get("total") else None,
                            caption="the executed time per layer, modelled (the motion model); dynamics: what "
                                    "accelerations add to the plan's lines (negative: faster than planned)"))
    else:
        parts.append(_note("the executed time per layer (execution.breakdown)", _RUN_MOTION))
    n = _layer_count(job)
    frames = [(f"paths of layer {k} of {n}{_diameter(job, k)}",
               job.figure(f"paths_layer{k}.png", f"tool-paths of layer {k} of {n}{_diameter(job, k)}",
                          f"paths_layer{k}.png", _RUN_PLAN)) for k in range(1, n + 1)]
    parts.append(_switcher("paths-layer", frames, "layer", start=1) if frames
                 else _note("paths_layerK.png", _RUN_PLAN))
    parts.append(_Html('<div class="figures two">'))
    parts.append(job.figure("layers.png", "the layers", "layers.png", _RUN_PLAN))
    parts.append(job.figure("speed_profile.png", "the speed profiles", "speed_profile.png", _RUN_PLAN))
    parts.append(_Html("</div>"))
    return _join(parts)


def _front(job: _Job) -> _Html:
    sched = _dict(job.report.get("schedule"))
    command = "run paintcam plan --strokes-mm auto"
    parts = [job.figure("front.png", "paint time against RMSE, over-paint and SSIM of every plan tried",
                        "front.png", command)]
    if not sched:
        parts.append(_note("the candidates of --strokes-mm auto (report.json schedule)", command))
        return _join(parts)
    bounds = [(f"RMSE bound {_num(sched.get('rmse_bound'), '.4f')} ({_num(sched.get('quality'), 'g', 'x')} the "
               f"raster's)")]
    if sched.get("overpaint_bound") is not None:
        bounds.append(f"over-paint bound {_pct(sched.get('overpaint_bound'))}")
    if sched.get("ssim_bound") is not None:
        bounds.append(f"SSIM floor {_num(sched.get('ssim_bound'), '.4f')}")
    chosen = [v for v in _list(sched.get("chosen")) if _is_num(v)]
    verdict = "chose" if sched.get("met") else "none met the bounds; closest:"
    parts.append(_tag("p", f"{verdict} {_mm_list(chosen)} of {len(_list(sched.get('candidates')))} plans "
                           f"({', '.join(bounds)})"))

    def is_chosen(c: dict) -> bool:
        return (_list(c.get("strokes_mm")) == chosen and c.get("time_weight") == sched.get("chosen_time_weight")
                and c.get("over_weight", 0.0) == (sched.get("chosen_over_weight") or 0.0))

    cands = sorted((_dict(c) for c in _list(sched.get("candidates"))),
                   key=lambda c: c["paint_time_s"] if _is_num(c.get("paint_time_s")) else math.inf)
    raster = _dict(sched.get("raster"))
    listed = cands + ([raster] if raster else [])
    rows = [[_mm_list(_list(c.get("strokes_mm"))) + (" (raster)" if c is raster else ""),
             _num(c.get("time_weight"), "g"), _num(c.get("over_weight"), "g"), _hms(c.get("paint_time_s")),
             _num(c.get("rmse"), ".4f"), _num(c.get("ssim"), ".4f"), _pct(c.get("overpaint_fraction")),
             "chosen" if c is not raster and is_chosen(c) else ""] for c in listed]
    parts.append(_table(["strokes", "time weight", "over-paint weight", "paint time (h:mm:ss, s)", "RMSE", "SSIM",
                         "over-paint", ""], rows, numeric=range(1, 7),
                        row_class=lambda i: "chosen" if rows[i][-1] else ("total" if listed[i] is raster else None),
                        caption="every plan tried, fastest first (modelled: each plan's simulated canvas)"))
    return _join(parts)


def _slug(text: str) -> str:
    return re.sub(r"[^a-z0-9_-]+", "-", text.lower()).strip("-") or "target"


def _program(job: _Job, target: str, anchor: str, p: dict, v: dict) -> _Html:
    facts: list[str] = []
    ctrl = _dict(p.get("controller")).get("name") or _dict(v.get("controller")).get("name") or "—"
    if p:
        files = _list(p.get("files"))
        facts.append(_facts([
            ("program", f"{p.get('folder', '—')}/{p.get('main', '—')}"),
            ("files", (f"{len(files):,} file(s) in {_num(p.get('parts'), ',d')} part(s), "
                       f"{_num(_m(_m(p.get('bytes'))), ',.1f', 'MB')}, {_num(p.get('lines'), ',d')} lines")),
            ("moves", _num(p.get("moves"), ",d")),
            ("program time", f"{_hms(p.get('time_s'))}, modelled on {ctrl}"),
            ("programmed time", f"{_hms(p.get('programmed_time_s'))} (the moves' own speeds, no controller)"),
            ("post warnings", _items(_list(p.get("warnings")))),
        ]))
    else:
        facts.append(_note(f"the {target} program's figures (report.json programs)", _RUN_POST))
    picture = _note(f"the dry run of {target}", _RUN_VERIFY)
    if v:
        facts.append(_facts([
            ("dry run", _verdict(v.get("passed"))),
            ("dry-run time", (f"{_hms(v.get('time_s'))} on {ctrl} (modelled), against the motion's "
                              f"{_hms(v.get('executed_time_s'))}")),
            ("RMSE vs plan", _num(v.get("rmse_vs_plan"), ".4f", "(intensity 0..1)")),
            ("RMSE vs target", _num(v.get("rmse_vs_target"), ".4f", "(intensity 0..1)")),
            ("RMSE vs motion", (f"{_num(v.get('rmse_vs_executed'), '.5f')} (bound "
                                f"{_num(_dict(v.get('bounds')).get('rmse_vs_executed'), 'g')})")),
            ("time vs motion", (f"{_pct(v.get('time_vs_executed'), '+.2f')} (bound "
                                f"{_pct(_dict(v.get('bounds')).get('time_vs_executed'), 'g')})")),
            ("problems", _items(_list(v.get("problems")))),
            ("warnings", _items(_list(v.get("warnings")))),
        ]))
        name = v.get("picture")
        if not (isinstance(name, str) and name and Path(name).name == name and name.endswith(".png")):
            name = f"verify_{target}.png"
        picture = job.figure(name, f"the dry run of {target}: the canvas its program paints on {ctrl} "
                                   "(modelled), and its differences", name, _RUN_VERIFY)
    else:
        facts.append(_note(f"the dry run of {target}", _RUN_VERIFY))
    head = _tag("h3", _join(["target ", _tag("code", target)]))
    return _tag("article", head + _tag("div", _join(facts), class_="figures two") + picture, id=anchor,
                class_="program")


def _verdict(passed: Any) -> _Html:
    if not isinstance(passed, bool):
        return _tag("span", "—", class_="muted")
    return _tag("strong", "passed" if passed else "FAILED", class_="pass" if passed else "fail")


def _programs(job: _Job) -> _Html:
    programs, verify = _dict(job.report.get("programs")), _dict(job.report.get("verify"))
    if not programs and not verify:
        return _join([_note("programs", _RUN_POST), _note("their dry runs", _RUN_VERIFY)])
    targets = list(programs) + [t for t in verify if t not in programs]
    anchors: dict[str, str] = {}
    for t in targets:   # unique ids, however the targets are named
        anchor = f"program-{_slug(t)}"
        anchors[t] = anchor if anchor not in anchors.values() else f"{anchor}-{len(anchors) + 1}"
    rows = []
    for t in targets:
        p, v = _dict(programs.get(t)), _dict(verify.get(t))
        rows.append([_tag("a", _tag("code", t), href=f"#{anchors[t]}"),
                     _num(len(_list(p.get("files"))), ",d") if p else "—", _num(p.get("moves"), ",d"),
                     _hms(p.get("time_s")), _hms(v.get("time_s")), _num(v.get("rmse_vs_plan"), ".4f"),
                     _num(v.get("rmse_vs_target"), ".4f"),
                     ("passed" if v.get("passed") else "FAILED") if v else "not verified"])
    parts = [_table(["target", "files", "moves", "program time (h:mm:ss, s)", "dry-run time (h:mm:ss, s)",
                     "RMSE vs plan", "RMSE vs target", "dry run"], rows, numeric=range(1, 7),
                    row_class=lambda i: "fail" if rows[i][-1] == "FAILED" else None,
                    caption="modelled: each program's time on its target's controller model; the dry run reads "
                            "the program back and paints it on that model")]
    if not verify:
        parts.append(_note("the dry runs", _RUN_VERIFY))
    parts += [_program(job, t, anchors[t], _dict(programs.get(t)), _dict(verify.get(t))) for t in targets]
    return _join(parts)


def _cell(job: _Job) -> _Html:
    cell = _dict(job.report.get("cell"))
    if not cell:
        return _join([_note("the cell's checks", _RUN_MOTION),
                      _note("reach.png (drawn for a robot cell)", _RUN_MOTION)])
    parts = []
    if cell.get("warning"):
        parts.append(_tag("p", cell["warning"], class_="note warn"))
    findings = [_dict(f) for f in _list(cell.get("findings"))]
    total = cell.get("findings_total", len(findings))
    parts.append(_facts([
        ("cell", f"{cell.get('name', '—')} ({cell.get('kind', '—')})"),
        ("source", cell.get("source", "—")),
        ("reachable", (f"{_pct(cell.get('reachable_fraction'), '.1f')} of "
                       f"{_num(cell.get('checked_points'), ',d')} checked points")),
        ("findings", (f"{_num(total, ',d')} (report.json lists "
                      f"{_num(cell.get('findings_listed', len(findings)), ',d')})")),
    ]))
    counts = _dict(cell.get("counts"))
    if counts:
        parts.append(_table(list(counts), [[_num(v, ",d") for v in counts.values()]], numeric=range(len(counts)),
                            caption="findings by kind"))
    if findings:
        shown = findings[:FINDINGS_SHOWN]
        rows = [[f.get("kind", "—"), _num(f.get("layer"), "d"), _num(f.get("path"), "d"), _num(f.get("point"), "d"),
                 ", ".join(_num(x, ".1f") for x in _list(f.get("xyz_mm"))) or "—", f.get("detail", "")]
                for f in shown]
        parts.append(_table(["kind", "layer", "path", "point", "xyz (mm)", "detail"], rows, numeric=(1, 2, 3, 4),
                            caption=f"the first {len(shown)} of {_num(total, ',d')} findings"))
    if cell.get("kind") == "robot":
        parts.append(job.figure("reach.png", f"where cell {cell.get('name', '—')} reaches the canvas", "reach.png",
                                _RUN_MOTION))
    else:
        parts.append(job.figure("reach.png", f"where cell {cell.get('name', '—')} reaches the canvas",
                                f"reach.png, which paintcam draws for a robot cell (this one is a "
                                f"{cell.get('kind', '—')})", "run paintcam plan --cell with a robot's cell file"))
    return _join(parts)


def _timelapse(job: _Job) -> _Html:
    t = _dict(job.report.get("timelapse"))
    still = job.figure("timelapse_last.png", "the time-lapse's last frame: the executed canvas, its layer and the "
                       "robot's time (modelled)", "timelapse_last.png", _RUN_MOTION)
    if not t:
        return _Html(still)
    facts = _facts([
        ("file", "timelapse.mp4 (beside this page)", "paintcam plan"),
        ("video", f"{_num(t.get('duration_s'), 'g', 's')}, {_num(t.get('frames'), 'd')} frames at "
                  f"{_num(t.get('fps'), 'g')} frames/s, {_num(t.get('width_px'), 'd')} x "
                  f"{_num(t.get('height_px'), 'd', 'px')}, {t.get('fourcc', '—')}, "
                  f"{_num(_m(_m(t.get('bytes'))), ',.1f', 'MB')}", "measured"),
        ("robot time shown", f"{_hms(t.get('execution_time_s'))}: "
                             f"{_num(t.get('robot_s_per_video_s'), ',.0f')} s of robot time per second of video",
         "modelled: the motion model"),
    ])
    return _Html(facts + still)


def _closed_loop(job: _Job) -> _Html:
    cl = _dict(job.report.get("closed_loop"))
    command = "run paintcam touchup JOB --photo PHOTO (or paintcam plan --start-canvas)"
    fig = job.figure("closed_loop.png", "target, the measured wall, what is missing (planned here) and the "
                     "predicted wall", "closed_loop.png", command)
    if not cl:
        return _join([_note("a plan on a measured wall (report.json closed_loop)", command), fig])
    m, p = _dict(cl.get("measured")), _dict(cl.get("predicted"))
    meas = _dict(job.report.get("measurement"))
    gun, reg = _dict(meas.get("gun")), _dict(meas.get("registration"))
    rows = [
        ("measured wall", f"RMSE {_num(m.get('rmse'), '.4f')}, over-paint {_pct(m.get('overpaint_fraction'))} "
                          "against the whole target", "measured: the photo"),
        ("predicted wall", f"RMSE {_num(p.get('rmse'), '.4f')}, over-paint {_pct(p.get('overpaint_fraction'))}",
         "modelled: the measured wall plus the plan's simulated paint"),
        ("planned from layer", _num(cl.get("from_layer"), "d"), str(cl.get("start_canvas", "—"))),
    ]
    if gun:
        rows.append(("the gun against its calibration",
                     f"dose x {_num(gun.get('dose_factor'), '.3f')}, sigma x {_num(gun.get('sigma_factor'), '.3f')}, "
                     f"offset {_mm_list(_list(gun.get('offset_mm')))}", "fitted: measured against planned"))
    if reg:
        rows.append(("registration", f"{len(_list(reg.get('found')))} markers, residual mean "
                                     f"{_num(reg.get('mean_mm'), '.3f', 'mm')}, max {_num(reg.get('max_mm'), '.3f', 'mm')}",
                     str(reg.get("model", "homography"))))
    return _join([_facts(rows), fig])


_SECTIONS: tuple[tuple[str, str, Callable[[_Job], _Html]], ...] = (
    ("summary", "Summary", _summary),
    ("canvases", "Canvases: target, plan, executed", _canvases),
    ("timelapse", "Time-lapse", _timelapse),
    ("paths", "Tool-paths and times per layer", _paths),
    ("front", "Paint time against quality (--strokes-mm auto)", _front),
    ("closed-loop", "The measured wall (touch-up)", _closed_loop),
    ("programs", "Programs and their dry runs", _programs),
    ("cell", "The cell's checks", _cell),
)

# ---------------------------------------------------------------------------------------------------------------------
# the page

_CSS = """
:root { --line: #d5dae0; --muted: #5b6670; --soft: #f5f7f9; --ink: #1c232b; }
* { box-sizing: border-box; }
body { margin: 0; color: var(--ink); background: #fff; line-height: 1.45;
  font: 15px/1.45 system-ui, -apple-system, "Segoe UI", Roboto, "Helvetica Neue", Arial, sans-serif; }
header, main { max-width: 1240px; margin: 0 auto; padding: 0 1.25rem; }
header { padding-top: 1.25rem; }
h1 { font-size: 1.5rem; margin: 0 0 .25rem; }
h2 { font-size: 1.2rem; margin: 0 0 .6rem; padding-bottom: .25rem; border-bottom: 1px solid var(--line); }
h3 { font-size: 1rem; margin: .8rem 0 .4rem; }
nav { display: flex; flex-wrap: wrap; gap: .3rem 1rem; margin: .5rem 0 1rem; font-size: .92rem; }
a { color: #1f5fa8; }
section { margin: 1.4rem 0 2rem; scroll-margin-top: .5rem; }
table { border-collapse: collapse; margin: .4rem 0 1rem; font-size: .88rem; }
caption { text-align: left; color: var(--muted); font-size: .85rem; padding: .2rem 0; caption-side: top; }
th, td { border: 1px solid var(--line); padding: .25rem .55rem; text-align: left; vertical-align: top; }
thead th { background: var(--soft); font-weight: 600; }
td.n { text-align: right; font-variant-numeric: tabular-nums; white-space: nowrap; }
table.facts th { font-weight: 600; white-space: nowrap; background: var(--soft); }
td.from { color: var(--muted); font-size: .82rem; }
tr.total td { font-weight: 600; background: var(--soft); }
tr.chosen td { background: #eaf4ea; font-weight: 600; }
tr.fail td { background: #fdecec; }
td ul { margin: 0; padding-left: 1.1rem; }
code { font: .9em ui-monospace, SFMono-Regular, Menlo, Consolas, monospace; }
figure { margin: 0 0 1rem; }
figure img { display: block; max-width: 100%; height: auto; border: 1px solid var(--line); background: #fff; }
figcaption { color: var(--muted); font-size: .82rem; margin-top: .25rem; }
.figures { display: grid; gap: 1rem; align-items: start; }
.figures.three { grid-template-columns: repeat(3, minmax(0, 1fr)); }
.figures.two { grid-template-columns: repeat(2, minmax(0, 1fr)); }
.figures h3 { margin-top: 0; }
@media (max-width: 800px) { .figures.three, .figures.two { grid-template-columns: 1fr; } }
.note { background: var(--soft); border-left: 3px solid #9aa5b1; padding: .35rem .7rem; color: var(--muted);
  margin: .4rem 0 .8rem; font-size: .9rem; }
.note.warn { border-left-color: #c77d00; background: #fff6e5; color: #5c3b00; }
.muted { color: var(--muted); font-size: .88rem; }
.pass { color: #1d7a33; } .fail { color: #b3261e; }
.controls { display: flex; align-items: center; gap: .6rem; margin: -.6rem 0 1rem; font-size: .88rem; }
.controls input { flex: 1; max-width: 22rem; }
.switcher.live .frame > figure > figcaption { display: none; }
article.program { border-top: 1px dashed var(--line); margin-top: 1rem; }
"""

# Shows one frame of each switcher at a time; marks <body data-ready="1"> once done (the browser test checks it).
_SCRIPT = """
(function () {
  "use strict";
  document.querySelectorAll(".switcher").forEach(function (box) {
    var input = box.querySelector("input[type=range]");
    var label = box.querySelector(".switch-label");
    var frames = box.querySelectorAll(".frame");
    if (!input || !frames.length) { return; }
    function show() {
      frames.forEach(function (frame) {
        var on = frame.getAttribute("data-frame") === String(input.value);
        frame.hidden = !on;
        if (on && label) { label.textContent = frame.getAttribute("data-label"); }
      });
    }
    input.addEventListener("input", show);
    box.querySelector(".controls").hidden = false;
    box.classList.add("live");
    show();
  });
  document.body.setAttribute("data-ready", "1");
})();
"""

_CSP = "default-src 'none'; img-src data:; style-src 'unsafe-inline'; script-src 'unsafe-inline'; base-uri 'none'; " \
       "form-action 'none'"


def _read_report(folder: Path) -> dict:
    path = folder / "report.json"
    if not folder.is_dir():
        raise InputError(f"job folder '{folder}': not a folder")
    try:
        report = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(f"job folder '{folder}': no report.json (not a paintcam job folder)") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{path}: cannot be read as JSON ({exc})") from None
    if not isinstance(report, dict):
        raise InputError(f"{path}: holds {type(report).__name__}, not the report's table")
    return report


def render_report_html(job_dir: str | Path, report: dict | None = None) -> str:
    """The text of ``report.html`` for the job folder ``job_dir`` (writes nothing): from ``report``, or the
    folder's ``report.json`` without it. Raises :class:`~paintcam.base.InputError` when the folder has no
    readable ``report.json`` (and no ``report`` is given)."""
    folder = Path(job_dir)
    job = _Job(folder, _read_report(folder) if report is None else report)
    name = folder.resolve().name or str(folder)
    nav = _join(_tag("a", title, href=f"#{key}") for key, title, _ in _SECTIONS)
    body = _join(_Html(f'<section id="{key}">') + _tag("h2", title) + build(job) + _Html("</section>")
                 for key, title, build in _SECTIONS)
    return (f'<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
            f'<meta http-equiv="Content-Security-Policy" content="{_CSP}">\n'
            f'<meta name="viewport" content="width=device-width, initial-scale=1">\n'
            f'<meta name="generator" content="paintcam">\n'
            f'<title>paintcam job {_e(name)}</title>\n<style>{_CSS}</style>\n</head>\n<body>\n'
            f'<header><h1>paintcam job <code>{_e(name)}</code></h1>'
            f'<p class="muted">From the job folder\'s report.json and pictures. Times and canvases marked '
            f'"modelled" come from paintcam\'s models (spray, motion, controllers), not from a robot.</p>'
            f'<nav>{nav}</nav></header>\n<main>\n{body}\n</main>\n<script>{_SCRIPT}</script>\n</body>\n</html>\n')


def write_report_html(job_dir: str | Path, report: dict | None = None) -> Path:
    """Write ``report.html`` into the job folder ``job_dir`` (atomically) from ``report`` (default: its
    ``report.json``) and its pictures; returns its path. Raises :class:`~paintcam.base.InputError` without a
    readable report.json. A job writes the page from the report it is about to write, before ``report.json``
    (which is written last: :func:`paintcam.job.write_report`)."""
    text = render_report_html(job_dir, report)
    return atomic_write_bytes(Path(job_dir) / "report.html", text.encode("utf-8"))


class _Headings(HTMLParser):
    """The ids of the <section>s that hold an <h2>."""

    def __init__(self) -> None:
        super().__init__(convert_charrefs=True)
        self.open: list[str | None] = []
        self.headed: set[str] = set()

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        if tag == "section":
            self.open.append(dict(attrs).get("id"))
        elif tag == "h2" and self.open and self.open[-1]:
            self.headed.add(self.open[-1])  # type: ignore[arg-type]

    def handle_endtag(self, tag: str) -> None:
        if tag == "section" and self.open:
            self.open.pop()


def missing_sections(html_text: str) -> list[str]:
    """The ids in :data:`SECTION_IDS` that ``html_text`` has no ``<section id=...>`` with an ``<h2>`` for."""
    parser = _Headings()
    parser.feed(html_text)
    parser.close()
    return [key for key in SECTION_IDS if key not in parser.headed]
