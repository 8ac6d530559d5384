"""Writers of small files in the published formats (highD, NGSIM, SUMO FCD) for the tests.

Every column of the published layout is written (the readers must find theirs among them);
columns a test does not set are 0.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

HIGHD_TRACKS = (
    "frame,id,x,y,width,height,xVelocity,yVelocity,xAcceleration,yAcceleration,"
    "frontSightDistance,backSightDistance,dhw,thw,ttc,precedingXVelocity,precedingId,"
    "followingId,leftPrecedingId,leftAlongsideId,leftFollowingId,rightPrecedingId,"
    "rightAlongsideId,rightFollowingId,laneId"
).split(",")
HIGHD_TRACKS_META = (
    "id,width,height,initialFrame,finalFrame,numFrames,class,drivingDirection,"
    "traveledDistance,minXVelocity,maxXVelocity,meanXVelocity,minDHW,minTHW,"
    "minTTC,numLaneChanges"
).split(",")
HIGHD_RECORDING_META = (
    "id,frameRate,locationId,speedLimit,month,weekDay,startTime,duration,"
    "totalDrivenDistance,totalDrivenTime,numVehicles,numCars,numTrucks,"
    "upperLaneMarkings,lowerLaneMarkings"
).split(",")
NGSIM_CSV = (
    "Vehicle_ID,Frame_ID,Total_Frames,Global_Time,Local_X,Local_Y,Global_X,Global_Y,"
    "v_Length,v_Width,v_Class,v_Vel,v_Acc,Lane_ID,Preceding,Following,Space_Headway,"
    "Time_Headway"
).split(",")


def write_csv(path: Path, columns: Sequence[str], rows: Sequence[dict[str, Any]]) -> Path:
    lines = [",".join(columns)]
    lines += [",".join(str(r.get(c, 0)) for c in columns) for r in rows]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def write_highd(
    directory: Path,
    tracks: Sequence[dict[str, Any]],
    vehicles: Sequence[dict[str, Any]],
    *,
    recording_id: int = 1,
    frame_rate: float = 25.0,
    upper: str = "8.50;12.50;16.50",
    lower: str = "21.00;25.00;29.00",
    meta_extra: Sequence[str] = (),
) -> Path:
    """One recording's three files; returns the tracks file."""
    stem = f"{recording_id:02d}"
    rec = {
        "id": recording_id,
        "frameRate": frame_rate,
        "locationId": 2,
        "speedLimit": -1,
        "upperLaneMarkings": upper,
        "lowerLaneMarkings": lower,
        "numVehicles": len(vehicles),
    }
    write_csv(directory / f"{stem}_recordingMeta.csv", HIGHD_RECORDING_META, [rec])
    meta_cols = [*HIGHD_TRACKS_META, *meta_extra]
    meta_rows = [{"class": "Car", **v} for v in vehicles]
    write_csv(directory / f"{stem}_tracksMeta.csv", meta_cols, meta_rows)
    return write_csv(directory / f"{stem}_tracks.csv", HIGHD_TRACKS, tracks)


def write_fcd(path: Path, steps: Sequence[tuple[float, Sequence[dict[str, Any]]]]) -> Path:
    """An ``<fcd-export>`` with one ``<timestep>`` per (time, vehicles' attributes)."""
    out = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        '<fcd-export xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" '
        'xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/fcd_file.xsd">',
    ]
    for t, vehicles in steps:
        out.append(f'    <timestep time="{t:.2f}">')
        for v in vehicles:
            attrs = " ".join(f'{k}="{val}"' for k, val in v.items())
            out.append(f"        <vehicle {attrs}/>")
        out.append("    </timestep>")
    out.append("</fcd-export>")
    path.write_text("\n".join(out) + "\n", encoding="utf-8")
    return path
