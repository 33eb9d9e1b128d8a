"""The record of a SITL run (an adapter: files), so that any run can be scored afterwards.

``--record DIR`` holds:

- ``meta.json``: the run's settings and clocks: per UAV its ``uav_id``, ``sysid``, detections ``key``,
  ``traffic_offset_s`` (traffic time = UAV time - offset) and ``clock_offset_s`` (batch ``t_s`` = UAV
  time + offset; the UNIX time of boot when detections are on the SYSTEM_TIME clock), the origin.
- ``truth.csv``: every ground vehicle, ``vehicle_id,t,x,y,vx,vy,ax,ay,label`` (sitl.traffic.truth),
  ``t`` in traffic time, ENU metres about the origin. Written at start, whole.
- ``uav_poses.csv``: one row per scan, the pose the scan was computed from:
  ``uav_id,seq,t_s,traffic_t_s,x,y,z,vx,vy,vz,q_w,q_x,q_y,q_z,gimbal_q_w,gimbal_q_x,gimbal_q_y,gimbal_q_z,
  gimbal_flags`` (``t_s`` as in the batch; vehicle attitude body -> NED; gimbal as
  GIMBAL_DEVICE_ATTITUDE_STATUS reports it).
- ``detections.csv``: one row per detection as sent (exact floats):
  ``uav_id,sensor_id,seq,t_s,t_pub_s,traffic_t_s,range_m,azimuth_rad,elevation_rad,sigma_range_m,
  sigma_azimuth_rad,sigma_elevation_rad,vehicle_id,is_clutter,truth_x,truth_y,truth_z``
  (``vehicle_id`` empty and truth empty for clutter; ``t_pub_s`` the publication time on the batch's
  clock).
- ``statustext_uav<N>.jsonl``: the STATUSTEXTs each emulated vehicle received (sitl.statustext_log).

With live SUMO traffic (``--scenario town``, sitl.traffic.sumo_live), ``truth.csv`` is written when the
run stops (the traffic is made as the run goes), with, beside it:

- ``truth_lanes.csv``: ``vehicle_id,t,x,y,speed_mps,heading_deg,edge,lane_index,lateral_offset_m,vtype``
  at every SUMO step (0.1 s): the vehicle's centre in ENU, SUMO's heading (deg clockwise from North),
  its edge and lane index, its lateral offset from the lane's centre line (sublane model, m, left
  positive) and its vehicle type; a vehicle parked off the lanes (a loiter's stop) has lane index -1
  and no lateral offset;
- ``lane_changes.csv``: ``vehicle_id,t,edge,from_lane,to_lane,reason``: SUMO's own lane-change output
  (``reason`` as SUMO gives it: ``speedGain``, ``keepRight``, ``strategic``, ``traci`` for an injected
  weave's requested changes, ...);
- ``behaviours.csv``: ``vehicle_id,behaviour,t_start_s,t_end_s,status,params``: each injected behaviour
  (the behaviour library's names), its truth interval, ``status`` ``done`` (it happened in full),
  ``partial`` or ``failed`` (empty interval), and its drawn parameters and what SUMO did (JSON);
- ``network.net.xml``: the SUMO network the traffic ran on, and ``network.json``: its placement in ENU
  (``offset_enu_m``: ENU = network coordinates + offset for a network without geo-reference, as
  ``--traffic-offset`` states it; ``enu_from_net_matrix``/``enu_from_net_offset_m``: the affine fit of
  a geo-referenced network's projection about the swarm origin); ``sumo/`` SUMO's own files.

Rows are flushed after each scan, so a run stopped by a signal leaves complete lines.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np

from sitl.sensor_process import Scan
from sitl.traffic.truth import Traffic, write_truth_csv

POSE_COLUMNS = (
    "uav_id",
    "seq",
    "t_s",
    "traffic_t_s",
    "x",
    "y",
    "z",
    "vx",
    "vy",
    "vz",
    "q_w",
    "q_x",
    "q_y",
    "q_z",
    "gimbal_q_w",
    "gimbal_q_x",
    "gimbal_q_y",
    "gimbal_q_z",
    "gimbal_flags",
)
DETECTION_COLUMNS = (
    "uav_id",
    "sensor_id",
    "seq",
    "t_s",
    "t_pub_s",
    "traffic_t_s",
    "range_m",
    "azimuth_rad",
    "elevation_rad",
    "sigma_range_m",
    "sigma_azimuth_rad",
    "sigma_elevation_rad",
    "vehicle_id",
    "is_clutter",
    "truth_x",
    "truth_y",
    "truth_z",
)


def _csv_text(s: str) -> str:
    """A CSV field (quoted when it holds a comma, a quote or a line break)."""
    s = str(s)
    if any(c in s for c in ',"\n\r'):
        return '"' + s.replace('"', '""') + '"'
    return s


def _f(x: float) -> str:
    """Exact float text (shortest repr), empty for NaN."""
    x = float(x)
    return "" if math.isnan(x) else repr(x)


class RunRecorder:
    """Writes a run's record into ``directory`` (created). :meth:`close` flushes and closes."""

    def __init__(self, directory: str | Path):
        self.directory = Path(directory)
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ValueError(
                f"record={str(directory)!r}: cannot create the directory ({exc.strerror})"
            ) from None
        self._poses = (self.directory / "uav_poses.csv").open("w", newline="", encoding="utf-8")
        self._dets = (self.directory / "detections.csv").open("w", newline="", encoding="utf-8")
        self._pw = csv.writer(self._poses, lineterminator="\n")
        self._dw = csv.writer(self._dets, lineterminator="\n")
        self._pw.writerow(POSE_COLUMNS)
        self._dw.writerow(DETECTION_COLUMNS)
        self._poses.flush()
        self._dets.flush()
        self.rows = {"poses": 0, "detections": 0}

    def statustext_path(self, uav_id: int) -> Path:
        return self.directory / f"statustext_uav{uav_id}.jsonl"

    def write_meta(self, meta: dict) -> None:
        (self.directory / "meta.json").write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")

    def write_truth(self, traffic: Traffic) -> int:
        """``truth.csv`` of every vehicle (with accelerations); returns the rows written."""
        return write_truth_csv(traffic, self.directory / "truth.csv", include_acc=True)

    def record_scan(self, scan: Scan) -> None:
        """One pose row and the scan's detection rows."""
        b, p, d = scan.batch, scan.pose, scan.detections
        off = b.t_s - scan.t_scan_s
        self._pw.writerow(
            [
                b.uav_id,
                b.seq,
                _f(b.t_s),
                _f(scan.traffic_t_s),
                *map(_f, p.pos_enu),
                *map(_f, p.vel_enu),
                *map(_f, p.vehicle_q),
                *map(_f, p.gimbal_q),
                int(p.gimbal_flags),
            ]
        )
        n = len(b)
        if n:
            t_pub = _f(scan.t_pub_s + off)
            head = f"{b.uav_id},{b.sensor_id},{b.seq},{_f(b.t_s)},{t_pub},{_f(scan.traffic_t_s)},"
            cols = (
                b.range_m,
                b.azimuth_rad,
                b.elevation_rad,
                b.sigma_range_m,
                b.sigma_azimuth_rad,
                b.sigma_elevation_rad,
            )
            floats = np.column_stack(cols).tolist()
            truth, clutter, ids = d.truth_enu.tolist(), d.is_clutter.tolist(), d.vehicle_ids.tolist()
            lines = []
            for i in range(n):
                f = floats[i]
                tx = ",," if clutter[i] else ",".join(map(repr, truth[i]))
                lines.append(f"{head}{','.join(map(repr, f))},{_csv_text(ids[i])},{int(clutter[i])},{tx}\n")
            self._dets.write("".join(lines))
        self.rows["poses"] += 1
        self.rows["detections"] += len(b)
        self._poses.flush()
        self._dets.flush()

    def close(self) -> None:
        for fh in (self._poses, self._dets):
            if not fh.closed:
                fh.close()
