"""A small, hand-made program for the post-processor tests: two layers in the ``motion.npz`` format.

Layer 1 (stroke 27 mm at standoff 65 mm): approach from 50 mm above, a square ring of 4 sides (10 mm
segments, speeds 100, 50, 25, 12.5 mm/s), a spray-off link, a stationary burst of 0.25 s, a retract.
Layer 2 (9 mm at 20 mm): a travel to the next start, an approach, a straight stroke of three 2 mm
segments at 40 mm/s, a retract. Numbers are exact in binary where possible, so the golden files do not
depend on the machine.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from paintcam.post.program import Program, ProgramSettings, build_program

SAMPLES = Path(__file__).resolve().parent.parent / "samples"
GOLDEN = Path(__file__).resolve().parent / "golden"
UPDATE = os.environ.get("PAINTCAM_UPDATE_GOLDEN", "") not in ("", "0")
PAINT, LINK, APPROACH, RETRACT, TRAVEL = range(5)


def _layer(rows: list[tuple[tuple[float, float, float], float, int, bool]]) -> dict[str, np.ndarray]:
    """rows: (end point, time of the move ending there, kind, spray command from there on)."""
    xyz = np.array([r[0] for r in rows], float)
    dt = np.array([r[1] for r in rows], float)
    t = np.cumsum(dt)
    step = np.linalg.norm(np.diff(xyz, axis=0, prepend=xyz[:1]), axis=1)
    speed = np.divide(step, dt, out=np.zeros_like(step), where=dt > 0)
    return {"xyz_mm": xyz, "speed_mm_s": speed, "kind": np.array([r[2] for r in rows], np.int8),
            "spray": np.array([r[3] for r in rows], bool), "t_s": t - t[0]}


def synthetic_motion() -> tuple[dict, dict[int, dict[str, np.ndarray]], list[dict]]:
    x0, y0, z1, z2 = 100.0, 200.0, 65.0, 20.0
    l1 = _layer([
        ((x0, y0, z1 + 50), 0.0, APPROACH, False),
        ((x0, y0, z1), 0.25, APPROACH, False),
        ((x0, y0, z1), 0.0, PAINT, True),                 # the spray command where the ring starts
        ((x0 + 10, y0, z1), 0.1, PAINT, True),
        ((x0 + 10, y0 + 10, z1), 0.2, PAINT, True),
        ((x0, y0 + 10, z1), 0.4, PAINT, True),
        ((x0, y0, z1), 0.8, PAINT, True),
        ((x0, y0, z1), 0.0, PAINT, False),
        ((x0 + 30, y0, z1), 0.125, LINK, False),
        ((x0 + 30, y0, z1), 0.0, PAINT, True),
        ((x0 + 30, y0, z1), 0.25, PAINT, True),           # a burst: no move, 0.25 s
        ((x0 + 30, y0, z1), 0.0, PAINT, False),
        ((x0 + 30, y0, z1 + 50), 0.25, RETRACT, False),
    ])
    l2 = _layer([
        ((x0 + 30, y0, z1 + 50), 0.0, TRAVEL, False),
        ((x0 + 40, y0 + 20, z2 + 50), 0.5, TRAVEL, False),
        ((x0 + 40, y0 + 20, z2), 0.25, APPROACH, False),
        ((x0 + 40, y0 + 20, z2), 0.0, PAINT, True),
        ((x0 + 42, y0 + 20, z2), 0.05, PAINT, True),
        ((x0 + 44, y0 + 20, z2), 0.05, PAINT, True),
        ((x0 + 46, y0 + 20, z2), 0.05, PAINT, True),
        ((x0 + 46, y0 + 20, z2), 0.0, PAINT, False),
        ((x0 + 46, y0 + 20, z2 + 50), 0.25, RETRACT, False),
    ])
    meta = {"cell": "test-cell", "valve_on_delay_s": 0.0, "valve_off_delay_s": 0.0}
    table = [{"diameter_mm": 27.0, "standoff_mm": z1}, {"diameter_mm": 9.0, "standoff_mm": z2}]
    return meta, {1: l1, 2: l2}, table


def small_program(name: str = "demo job", settings: ProgramSettings = ProgramSettings(merge_speed_tolerance=0.0)
                  ) -> Program:
    """The hand-made program, every motion row its own move (no merging: the tests count them)."""
    meta, layers, table = synthetic_motion()
    return build_program(name, meta, layers, table, settings)


def ur10_cell():
    from paintcam.motion.cell import load_cell

    return load_cell(SAMPLES / "cells" / "ur10.toml")


def gantry_cell():
    from paintcam.motion.cell import load_cell

    return load_cell(SAMPLES / "cells" / "gantry.toml")


def long_program(segments: int = 300, name: str = "long job") -> Program:
    """One layer: a serpentine of ``segments`` 2 mm moves at speeds 20 to 80 mm/s with the spray on, a
    0.125 s burst in the middle, an approach and a retract."""
    rows = [((10.0, 10.0, 70.0), 0.0, 2, False), ((10.0, 10.0, 20.0), 0.25, 2, False), ((10.0, 10.0, 20.0), 0.0, 0, True)]
    x, y = 10.0, 10.0
    for i in range(segments):
        x += 2.0 if (i // 50) % 2 == 0 else -2.0
        if i % 50 == 49:
            y += 2.0
        rows.append(((x, y, 20.0), 2.0 / (20.0 + 60.0 * ((i * 7) % 11) / 10.0), 0, True))
        if i == segments // 2:
            rows.append(((x, y, 20.0), 0.125, 0, True))
    rows += [((x, y, 20.0), 0.0, 0, False), ((x, y, 70.0), 0.25, 3, False)]
    meta = {"cell": "test", "valve_on_delay_s": 0.0, "valve_off_delay_s": 0.0}
    return build_program(name, meta, {1: _layer(rows)}, [{"diameter_mm": 9.0, "standoff_mm": 20.0}],
                         ProgramSettings(merge_speed_tolerance=0.0))


def check_golden(path: Path, text: str) -> None:
    """``text`` equals the golden file ``path`` byte for byte; with PAINTCAM_UPDATE_GOLDEN=1 it is written."""
    if UPDATE:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding="ascii")
    assert path.is_file(), f"missing golden file {path}; run with PAINTCAM_UPDATE_GOLDEN=1"
    assert text == path.read_text(encoding="ascii"), f"{path.name} differs from its golden file"
