"""Time and peak memory of ``tas import highd`` on a synthetic recording the size of a real one.

Writes a highD recording (``XX_tracks.csv`` with all 25 published columns, ``XX_tracksMeta.csv``,
``XX_recordingMeta.csv``) of ``--frames`` frames at 25 Hz and about ``--rows`` rows: three lanes
per carriageway, vehicles entering each lane at a fixed interval at the lane's speed, so every
follower has its leader (the vehicle that entered before it) while both are on the 420 m road.
Then runs ``tas import highd`` in a child process (``python -m tas.cli``) and prints the wall time,
the child's peak resident memory and the rows per second.

``--fcd SECONDS ...``: instead, SUMO runs of these lengths on a 3 km three-lane road and
``tas import fcd`` on their FCD output (memory should not grow with the length), beside a bare
``xml.etree.ElementTree.iterparse`` that only counts the vehicles.

``--lxd-io DIR``: also load the same recording with the ``lxd-io`` package installed in DIR
(``pip install --target DIR lxd-io``) and read every track's columns once, for comparison.

    python benchmarks/bench_import.py                       # 1.5 M rows, 100 000 frames
    python benchmarks/bench_import.py --rows 200000 --frames 20000
    python benchmarks/bench_import.py --fcd 600 3600
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

FRAME_RATE_HZ = 25.0
ROAD_M = 420.0
LANE_SPEEDS_MPS = (24.0, 30.0, 36.0)  # rightmost to leftmost, both carriageways
TRACKS_HEADER = (
    "frame,id,x,y,width,height,xVelocity,yVelocity,xAcceleration,yAcceleration,"
    "frontSightDistance,backSightDistance,dhw,thw,ttc,precedingXVelocity,"
    "precedingId,followingId,leftPrecedingId,leftAlongsideId,leftFollowingId,"
    "rightPrecedingId,rightAlongsideId,rightFollowingId,laneId"
)


def _vehicles(frames: int, rows: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Per vehicle: entry frame, lane id, direction, speed, length; the entry interval is
    chosen so that the tracks total about ``rows`` rows."""
    frames_on_road = np.array([ROAD_M / v * FRAME_RATE_HZ for v in LANE_SPEEDS_MPS])
    per_lane_rows_per_frame = rows / frames / (2 * len(LANE_SPEEDS_MPS))
    interval = np.maximum(1, np.round(frames_on_road / per_lane_rows_per_frame)).astype(int)
    out: dict[str, list[np.ndarray]] = {k: [] for k in ("start", "lane", "dir", "v", "length")}
    for direction, lane_ids in ((1, (2, 3, 4)), (2, (8, 7, 6))):  # rightmost lane first
        for k, lane_id in enumerate(lane_ids):
            start = np.arange(0, frames, interval[k])
            out["start"].append(start)
            out["lane"].append(np.full(start.size, lane_id))
            out["dir"].append(np.full(start.size, direction))
            out["v"].append(np.full(start.size, LANE_SPEEDS_MPS[k]))
            truck = rng.random(start.size) < (0.3 if k == 0 else 0.0)
            out["length"].append(
                np.where(truck, rng.uniform(12, 16, start.size), rng.uniform(4, 5, start.size))
            )
    cat = {k: np.concatenate(v) for k, v in out.items()}
    order = np.lexsort((cat["lane"], cat["start"]))  # ids in order of entry
    return {k: v[order] for k, v in cat.items()}


def write_recording(directory: Path, frames: int, rows: int, seed: int = 0) -> Path:
    """The three files of recording 01; returns the tracks file."""
    rng = np.random.default_rng(seed)
    veh = _vehicles(frames, rows, rng)
    n = veh["start"].size
    ids = np.arange(1, n + 1)
    dur = np.ceil((ROAD_M - veh["length"]) / veh["v"] * FRAME_RATE_HZ).astype(int)
    end = np.minimum(veh["start"] + dur, frames) - 1  # last frame on the road
    prev = np.full(n, -1)  # the vehicle that entered the same lane before
    for lane in np.unique(veh["lane"]):
        members = np.flatnonzero(veh["lane"] == lane)
        prev[members[1:]] = members[:-1]
    counts = end - veh["start"] + 1
    vi = np.repeat(np.arange(n), counts)  # the vehicle of each row
    frame = veh["start"][vi] + (np.arange(vi.size) - np.repeat(np.cumsum(counts) - counts, counts))
    travelled = veh["v"][vi] * (frame - veh["start"][vi]) / FRAME_RATE_HZ
    upper = veh["dir"][vi] == 1
    x = np.where(upper, ROAD_M - travelled - veh["length"][vi], travelled)
    lane_y = {2: 9.0, 3: 13.0, 4: 17.0, 6: 22.0, 7: 26.0, 8: 30.0}
    y = np.array([lane_y[int(k)] for k in veh["lane"]])[vi]
    p = prev[vi]
    has = (p >= 0) & (frame <= np.where(p >= 0, end[np.maximum(p, 0)], -1))
    sign = np.where(upper, -1.0, 1.0)
    vx = sign * veh["v"][vi] + rng.normal(0, 0.05, vi.size)
    cols = np.zeros((vi.size, 25))
    cols[:, 0], cols[:, 1], cols[:, 2], cols[:, 3] = frame + 1, ids[vi], x, y
    cols[:, 4], cols[:, 5], cols[:, 6] = veh["length"][vi], 2.0, vx
    cols[:, 8] = rng.normal(0, 0.2, vi.size)
    cols[:, 15] = np.where(has, sign * veh["v"][np.maximum(p, 0)], 0.0)
    cols[:, 16] = np.where(has, ids[np.maximum(p, 0)], 0)
    cols[:, 24] = veh["lane"][vi]
    fmt = ["%d", "%d", "%.2f", "%.2f", "%.2f", "%.2f", "%.2f"] + ["%.2f"] * 9 + ["%d"] * 9
    tracks = directory / "01_tracks.csv"
    np.savetxt(tracks, cols, fmt=fmt, delimiter=",", header=TRACKS_HEADER, comments="")
    with open(directory / "01_tracksMeta.csv", "w") as fh:
        fh.write("id,width,height,initialFrame,finalFrame,numFrames,class,drivingDirection\n")
        for k in range(n):
            cls = "Truck" if veh["length"][k] > 10 else "Car"
            fh.write(
                f"{ids[k]},{veh['length'][k]:.2f},2.00,{veh['start'][k] + 1},"
                f"{end[k] + 1},{counts[k]},{cls},{veh['dir'][k]}\n"
            )
    (directory / "01_recordingMeta.csv").write_text(
        "id,frameRate,locationId,speedLimit,duration,upperLaneMarkings,lowerLaneMarkings\n"
        f"1,{FRAME_RATE_HZ:g},1,-1,{frames / FRAME_RATE_HZ:.2f},7.0;11.0;15.0;19.0,"
        "20.0;24.0;28.0;32.0\n"
    )
    return tracks


_MEASURE = (
    "import resource, subprocess, sys; subprocess.run(sys.argv[1:], check=True); "
    "r = resource.getrusage(resource.RUSAGE_CHILDREN); "
    "print(r.ru_utime + r.ru_stime, r.ru_maxrss)"
)


def _child(argv: list[str], env: dict[str, str] | None = None) -> tuple[float, float, float]:
    """Wall time [s], CPU time [s] and peak resident memory [MiB] of one command, run under a
    small Python parent of its own (Linux: ``ru_maxrss`` in KiB of its only child)."""
    t0 = time.perf_counter()
    done = subprocess.run(
        [sys.executable, "-c", _MEASURE, *argv],
        check=True,
        env=env,
        stdout=subprocess.PIPE,
        text=True,
    )
    wall = time.perf_counter() - t0
    cpu, peak_kib = done.stdout.split()[-2:]
    return wall, float(cpu), int(peak_kib) / 1024.0


LXD_SCRIPT = """
import sys, time
from pathlib import Path
from lxd_io import Dataset
root = Path(sys.argv[1])
ds = Dataset(root, "highd", 1, 0)
rec = ds.get_recording(1)
n = 0
for tid in rec.track_ids:
    tr = rec.get_track(tid)
    n += tr.get_data("xVelocity").size
print(f"lxd-io: {n} rows read track by track", file=sys.stderr)
"""


ROUTES = """<routes>
    <vType id="car" length="4.5" maxSpeed="40" speedDev="0.1"/>
    <vType id="aggr" length="4.5" accel="4.0" decel="6.0" tau="0.4" speedFactor="1.3"/>
    <vType id="truck" vClass="truck" length="12.0" maxSpeed="25"/>
    <route id="r" edges="A0B0"/>
    <flow id="c" type="car" route="r" begin="0" end="{end}" vehsPerHour="1800"
          departLane="random" departSpeed="max"/>
    <flow id="t" type="truck" route="r" begin="0" end="{end}" vehsPerHour="200" departLane="0"/>
    <flow id="a" type="aggr" route="r" begin="0" end="{end}" vehsPerHour="300"
          departLane="random" departSpeed="max"/>
</routes>
"""
ITERPARSE_SCRIPT = """
import sys, xml.etree.ElementTree as ET
n = 0
for _, el in ET.iterparse(sys.argv[1]):
    if el.tag == "vehicle":
        n += 1
    elif el.tag == "timestep":
        el.clear()
print(f"iterparse: {n} vehicles", file=sys.stderr)
"""


def sumo_fcd(directory: Path, seconds: float) -> Path:
    """FCD of a SUMO run: a 3 km three-lane road, three vehicle types, ``seconds`` long."""
    net, routes, fcd = directory / "net.net.xml", directory / "r.rou.xml", directory / "fcd.xml"
    subprocess.run(
        [
            "netgenerate",
            "--grid",
            "--grid.x-number",
            "2",
            "--grid.y-number",
            "1",
            "--grid.length",
            "3000",
            "--default.lanenumber",
            "3",
            "--default.speed",
            "36",
            "--output-file",
            str(net),
        ],
        check=True,
        capture_output=True,
    )
    routes.write_text(ROUTES.format(end=seconds))
    subprocess.run(
        [
            "sumo",
            "-n",
            str(net),
            "-r",
            str(routes),
            "--end",
            str(seconds),
            "--seed",
            "1",
            "--no-step-log",
            "--no-warnings",
            "--fcd-output",
            str(fcd),
        ],
        check=True,
    )
    return fcd


def bench_fcd(work: Path, durations: list[float]) -> None:
    """``tas import fcd`` and a bare ``iterparse`` (clearing each time step) on SUMO runs."""
    print(
        "| FCD of | samples | MiB | tas import fcd wall / CPU [s] | peak [MiB] | "
        "iterparse wall / CPU [s] | peak [MiB] |\n|---|---|---|---|---|---|---|"
    )
    for seconds in durations:
        d = work / f"fcd_{seconds:g}"
        d.mkdir(parents=True, exist_ok=True)
        fcd = sumo_fcd(d, seconds)
        samples = fcd.read_bytes().count(b"<vehicle ")
        cmd = [
            sys.executable,
            "-m",
            "tas.cli",
            "import",
            "fcd",
            str(fcd),
            "-o",
            str(d / "obs.jsonl"),
            "--vtypes",
            str(d / "r.rou.xml"),
            "--quiet",
        ]
        w, c, m = _child(cmd)
        iw, ic, im = _child([sys.executable, "-c", ITERPARSE_SCRIPT, str(fcd)])
        print(
            f"| {seconds:g} s | {samples} | {fcd.stat().st_size / 2**20:.0f} | {w:.1f} / "
            f"{c:.1f} | {m:.0f} | {iw:.1f} / {ic:.1f} | {im:.0f} |"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--rows", type=int, default=1_500_000)
    ap.add_argument("--frames", type=int, default=100_000)
    ap.add_argument("--dir", default=None, help="keep the recording and output here")
    ap.add_argument("--lxd-io", default=None, metavar="DIR", help="lxd-io installed in DIR")
    ap.add_argument(
        "--fcd",
        type=float,
        nargs="+",
        default=None,
        metavar="SECONDS",
        help="instead: tas import fcd on SUMO runs of these lengths [s]",
    )
    args = ap.parse_args()
    work = Path(args.dir or tempfile.mkdtemp(prefix="bench_import_"))
    work.mkdir(parents=True, exist_ok=True)
    if args.fcd:
        bench_fcd(work, args.fcd)
        return
    data = work / "highd" / "data"
    data.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    tracks = write_recording(data, args.frames, args.rows)
    n_rows = sum(1 for _ in open(tracks)) - 1
    size_mib = tracks.stat().st_size / 2**20
    print(
        f"recording: {n_rows} rows, {args.frames} frames, {size_mib:.0f} MiB "
        f"(written in {time.perf_counter() - t0:.1f} s)"
    )
    out = work / "obs.jsonl"
    cmd = [sys.executable, "-m", "tas.cli", "import", "highd", str(tracks), "-o", str(out)]
    print(
        f"load average before: {' '.join(f'{x:.1f}' for x in os.getloadavg())} "
        f"({os.cpu_count()} cores)"
    )
    wall, cpu, peak = _child(cmd)
    print(
        "| tool | rows | wall [s] | CPU [s] | peak memory [MiB] |\n|---|---|---|---|---|\n"
        f"| tas import highd | {n_rows} | {wall:.1f} | {cpu:.1f} | {peak:.0f} |"
    )
    if args.lxd_io:
        (data / "01_highway.png").write_bytes(b"")  # lxd-io lists a recording with its image only
        path = os.pathsep.join([args.lxd_io, os.environ.get("PYTHONPATH", "")])
        env = {**os.environ, "PYTHONPATH": path}
        lw, lc, lp = _child([sys.executable, "-c", LXD_SCRIPT, str(work / "highd")], env)
        print(
            f"| lxd-io: load, each track's xVelocity | {n_rows} | {lw:.1f} | {lc:.1f} | {lp:.0f} |"
        )


if __name__ == "__main__":
    main()
