"""The weaving scenario through the full chain at the paper's noise, reported in the manner of Figures 9-14.

    python -m bench.weaving_report --seed 0 --out out/weaving [--speed 12] [--seeds 0]

Section 6.3's weaving vehicle (sitl.traffic.scenarios.weaving: left lane change at 31.5 s and back 4 s
later, right at 39 s and back 4 s later, an abrupt lane change near 50 s), two UAVs on the paper's orbits
at the paper's noise (ERRATA point 12), per-UAV Singer Kalman filters and Covariance Intersection
(bench.recognition.fused_tracks, as bench.table1), then groundlink.chain: RTS smoothing of the fused
track, recognise() and alerts. Three settings are shown side by side:

- ``paper on truth``: the paper's profile and rules on the noise-free positions (what Figures 10-14
  show when the estimates are exact);
- ``paper``: the paper's profile and rules on the smoothed fused track of the paper's chain (eq. 5);
- ``default``: the project's profile and rules on the smoothed fused track of the project's chain
  (detections conditioned on the ground, payload.maths.ground_constraint; states and covariances).

Panels of ``weaving_seed{N}.png``: (a) the trajectory, the UAV1 ground-plane measurements and the
smoothed estimate; (b) Figure 9: one moving window of N = 4 smoothed estimates (o) and its virtual
samples (x, c = 5) with the truth; (c) Figure 9, lower: the analytic forward acceleration, curvature and
yaw rate on the virtual samples; (d) the lateral offset from the road, truth and smoothed; (e) Figures
10-11: the mode history of each setting; (f) Figure 12: the exact-match counts of '2'/'7' and of
'27'/'72' in the sliding 30-sample window and where the weaving rule declares worrying; (g) Figures 13-14:
'4742' by exact matching and by approximate matching (edit distance <= 3 of 5-symbol windows), and the
default's class-weighted '4742-like'. ``weaving_seed{N}.json`` holds the figures: per setting the alerts,
whether weaving was declared worrying (and when), and whether the '4742' rules hold near the abrupt lane
change (48-60 s) and elsewhere. ``--seeds M`` also runs seeds 0..M-1 and reports the shares.

This is a report, not the ground link: it imports the emulator (sitl) and bench.recognition, inside
:func:`simulate` only; run it from the repository root.

Figures, with the command, machine and date of each run, and their history: docs/benchmarks.md
(bench.weaving_report).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from groundlink.behaviours import Library, load_library, rule_masks
from groundlink.chain import SmoothedTrack, extract_alerts, recognise_track, smooth_estimates
from groundlink.maths.approximation import window_fit
from groundlink.maths.modes import MODE_NAMES, driving_quantities
from groundlink.profile import Profile, load_profile
from groundlink.recognition import Recognition, recognise

SETTINGS = ("paper on truth", "paper", "default")
WEAVE_S = (31.5, 45.0)  # the weave: first lane change starts, last one ends
ABRUPT_S = (50.0, 51.0)
NEAR_ABRUPT_S = (48.0, 60.0)  # where a detection of the abrupt change may fall (the default's modes lag)
FIT_WINDOW_END_S = 33.0  # Figure 9's window: the end of the first lane change


@dataclass(frozen=True)
class WeavingRun:
    """One seed: truth ``t_s`` (K,), ``pos`` (K, 2); UAV1 ground-plane measurements ``z1`` (K, 2, the paper's
    eq. 5); the smoothed fused track of the project's chain (``track``: detections conditioned on the
    ground, bench.recognition.CONVERSION) and of the paper's (``paper_track``: eq. 5), from the third
    sample (eq. 7's start)."""

    seed: int
    speed_mps: float
    t_s: np.ndarray
    pos: np.ndarray
    z1: np.ndarray
    track: SmoothedTrack
    paper_track: SmoothedTrack


def simulate(seed: int, speed_mps: float = 12.0) -> WeavingRun:
    """Truth, two UAVs' measurements, Kalman per UAV, CI, RTS (module docstring)."""
    from bench.recognition import CONVERSION, fused_tracks
    from bench.table1 import FIRST_STEP, ground_measurements
    from sitl.paper_series import measure
    from sitl.traffic.scenarios import uavs, weaving

    truth = weaving(seed, speed_mps=speed_mps)
    fused = fused_tracks([truth], [seed])
    z1, _ = ground_measurements([measure(truth, uavs(2)[0], np.random.default_rng([seed, 7919, 0]))])
    t = truth.t_s[FIRST_STEP:]
    tracks = {name: smooth_estimates(t, fused[conv][0][0, FIRST_STEP:], fused[conv][1][0, FIRST_STEP:])
              for name, conv in CONVERSION.items()}
    return WeavingRun(seed, speed_mps, truth.t_s[FIRST_STEP:], truth.pos[FIRST_STEP:], z1[0, FIRST_STEP:],
                      tracks["default"], tracks["paper"])


@dataclass(frozen=True)
class Analysis:
    """One setting's recognition, its alerts and the per-sample rule values used by the panels."""

    name: str
    recognition: Recognition
    alerts: list
    values: dict  # rule name -> (holds (K,), {condition label: (K,) values})


def analyse(run: WeavingRun,
            settings: dict[str, tuple[Profile, Library]] | None = None) -> dict[str, Analysis]:
    """Recognise the run in each setting (module docstring)."""
    if settings is None:
        settings = {"paper on truth": (load_profile("paper"), load_library("paper")),
                    "paper": (load_profile("paper"), load_library("paper")),
                    "default": (load_profile("default"), load_library("default"))}
    out = {}
    for name, (prof, lib) in settings.items():
        if name == "paper on truth":
            rec = recognise(run.t_s, run.pos, prof, lib)
            xy = run.pos
        else:
            track = run.paper_track if name == "paper" else run.track
            rec = recognise_track(track, prof, lib)
            xy = track.xy
        alerts, _ = extract_alerts(f"weaver{run.seed}", run.t_s, xy, rec.raised)
        values = {r.name: rule_masks(lib, r, rec.symbols, None) for r in lib.rules
                  if all(c.kind != "feature" for c in r.when)}
        out[name] = Analysis(name, rec, alerts, values)
    return out


def _holds_in(a: Analysis, t: np.ndarray, rule: str, span: tuple[float, float]) -> bool:
    if rule not in a.values:
        return False
    sel = (t >= span[0]) & (t <= span[1])
    return bool(a.values[rule][0][sel].any())


def summarise(run: WeavingRun, res: dict[str, Analysis]) -> dict:
    """The figures of one seed (module docstring)."""
    t = run.t_s
    out = {"seed": run.seed, "speed_mps": run.speed_mps,
           "smoothed_mean_abs_error_m": np.abs(run.track.xy - run.pos).mean(axis=0).round(3).tolist()}
    for name, a in res.items():
        worrying = [al.t_s for al in a.alerts if al.level == "worrying" and al.t_s >= WEAVE_S[0]]
        approx = "4742-approximate" if "4742-approximate" in a.values else "4742-like"
        outside = (t < NEAR_ABRUPT_S[0]) | (t > NEAR_ABRUPT_S[1])
        out[name] = {
            "alerts": [[al.behaviour, al.level, al.t_s] for al in a.alerts],
            "worrying": bool(worrying),
            "first_worrying_s": min(worrying) if worrying else None,
            "exact_4742_near_abrupt": _holds_in(a, t, "4742-exact", NEAR_ABRUPT_S),
            "approx_4742_near_abrupt": _holds_in(a, t, approx, NEAR_ABRUPT_S),
            "approx_4742_share_elsewhere": round(float(a.values[approx][0][outside].mean()), 3)
            if approx in a.values else None,
            "lane_change_symbols": int(sum(a.recognition.symbols.count(c) for c in "27")),
        }
    return out


# ------------------------------------------------------------------------------------------ plotting


def _lateral(run: WeavingRun, xy: np.ndarray) -> np.ndarray:
    """Offset to the left of the road line (the truth's first-to-last chord), m."""
    u = run.pos[-1] - run.pos[0]
    u = u / np.linalg.norm(u)
    n = np.array([-u[1], u[0]])
    return (xy - run.pos[0]) @ n


def _shade(ax) -> None:
    ax.axvspan(*WEAVE_S, color="tab:orange", alpha=0.12, lw=0)
    ax.axvspan(*ABRUPT_S, color="tab:red", alpha=0.18, lw=0)


def plot(run: WeavingRun, res: dict[str, Analysis], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = run.t_s
    sm = run.track
    fig = plt.figure(figsize=(15, 17))
    gs = fig.add_gridspec(4, 2, height_ratios=[1.1, 1.0, 1.2, 1.2], hspace=0.35, wspace=0.2)

    ax = fig.add_subplot(gs[0, 0])  # (a)
    ax.plot(run.z1[:, 0], run.z1[:, 1], ".", ms=3, color="0.65", label="UAV1 measurements (ground plane)")
    ax.plot(run.pos[:, 0], run.pos[:, 1], "k-", lw=1.5, label="truth")
    ax.plot(sm.xy[:, 0], sm.xy[:, 1], "-", color="tab:red", lw=1, label="smoothed CI track")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(f"(a) weaving, seed {run.seed}, {run.speed_mps:g} m/s, paper's noise, two UAVs")
    ax.set_xlabel("x East (m)")
    ax.set_ylabel("y North (m)")
    ax.legend(fontsize=8)

    k_end = int(np.argmin(np.abs(t - FIT_WINDOW_END_S)))
    fit = window_fit(t, sm.xy, window=4, virtual_factor=5)
    w = k_end - 3
    ax = fig.add_subplot(gs[0, 1])  # (b) Figure 9, upper
    lo, hi = max(0, w - 6), min(len(t), k_end + 7)
    ax.plot(run.pos[lo:hi, 0], run.pos[lo:hi, 1], "k-", lw=1, label="truth")
    ax.plot(sm.xy[w:k_end + 1, 0], sm.xy[w:k_end + 1, 1], "o", mfc="none", color="tab:blue", ms=8,
            label="smoothed estimates (window, N = 4)")
    ax.plot(fit.pos[w, :, 0], fit.pos[w, :, 1], "x", color="tab:red", label="virtual samples (c = 5)")
    box = np.vstack([sm.xy[w:k_end + 1], run.pos[w:k_end + 1]])
    centre, half = box.mean(axis=0), max(np.ptp(box, axis=0).max() / 2 + 3.0, 8.0)
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_aspect("equal")
    ax.set_title(f"(b) Fig. 9: moving-window fit, {t[w]:.1f}-{t[k_end]:.1f} s")
    ax.set_xlabel("x East (m)")
    ax.set_ylabel("y North (m)")
    ax.legend(fontsize=8)

    ax = fig.add_subplot(gs[1, 0])  # (c) Figure 9, lower
    speed, theta, a_f = driving_quantities(fit.vel[w], fit.acc[w])
    tv = fit.t_s[w]
    ax.plot(tv, a_f, "-o", ms=3, label="forward acceleration a_f (m/s^2)")
    ax.plot(tv, fit.curvature[w] * 100, "-s", ms=3, label="curvature x 100 (1/m)")
    ax.plot(tv, theta, "-^", ms=3, label="yaw rate theta (rad/s)")
    ax.axhline(0.8, color="k", ls=":", lw=1, label="paper's |theta| threshold 0.8")
    ax.axhline(-0.8, color="k", ls=":", lw=1)
    ax.set_title("(c) Fig. 9: analytic derivatives on the virtual samples")
    ax.set_xlabel("t (s)")
    ax.legend(fontsize=8)

    ax = fig.add_subplot(gs[1, 1])  # (d)
    ax.plot(t, _lateral(run, run.pos), "k-", label="truth")
    ax.plot(t, _lateral(run, sm.xy), "-", color="tab:red", label="smoothed")
    ax.plot(t, _lateral(run, run.z1), ".", ms=2, color="0.6", label="UAV1 measurement")
    ax.set_ylim(-12, 12)
    _shade(ax)
    ax.set_title("(d) lateral offset from the road (m); weave and abrupt change shaded")
    ax.set_xlabel("t (s)")
    ax.legend(fontsize=8)

    ax = fig.add_subplot(gs[2, :])  # (e) Figures 10-11
    for i, (name, a) in enumerate(res.items()):
        m = a.recognition.modes.astype(float)
        m[m < 0] = np.nan
        ax.step(t, m + 10 * (len(res) - 1 - i), where="post", label=name)
        ax.text(t[-1] + 0.5, 10 * (len(res) - 1 - i) + 4, name, fontsize=9, va="center")
    ax.set_xlim(t[0] - 1, t[-1] + 8)
    ax.set_yticks([10 * j + k for j in range(len(res)) for k in range(9)])
    ax.set_yticklabels([str(k) for _ in range(len(res)) for k in range(9)], fontsize=6)
    _shade(ax)
    ax.set_title("(e) Figs. 10-11: driving modes (" + ", ".join(f"{k} {v}" for k, v in MODE_NAMES.items())
                 + ")", fontsize=9)
    ax.set_xlabel("t (s)")

    ax = fig.add_subplot(gs[3, 0])  # (f) Figure 12
    styles = {"paper on truth": "--", "paper": "-"}
    for name, ls in styles.items():
        holds, vals = res[name].values["weaving"]
        c27, crapid = list(vals.values())
        ax.plot(t, c27, ls, color="tab:blue", label=f"#'2'/'7' in 30 samples ({name})")
        ax.plot(t, crapid, ls, color="tab:green", label=f"#'27'/'72' ({name})")
        if holds.any():
            ax.plot(t[holds], np.full(holds.sum(), -0.5 if name == "paper" else -1.0), "|", color="tab:red",
                    ms=8, label=f"weaving worrying ({name})")
    ax.axhline(4, color="k", ls=":", lw=1)
    _shade(ax)
    ax.set_title("(f) Fig. 12: exact matching and the weaving rule (>3 lane changes, >=1 rapid)")
    ax.set_xlabel("t (s)")
    ax.legend(fontsize=7)

    ax = fig.add_subplot(gs[3, 1])  # (g) Figures 13-14
    rows = [("paper on truth", "4742-exact", "exact '4742', paper on truth"),
            ("paper on truth", "4742-approximate", "approx. '4742' (d <= 3), paper on truth"),
            ("paper", "4742-exact", "exact '4742', paper"),
            ("paper", "4742-approximate", "approx. '4742' (d <= 3), paper"),
            ("default", "4742-like", "'4742-like' (class-weighted), default")]
    for j, (name, rule, _) in enumerate(rows):
        if rule in res[name].values:
            holds = res[name].values[rule][0]
            ax.plot(t[holds], np.full(holds.sum(), j), "s", ms=3)
    ax.set_yticks(range(len(rows)))
    ax.set_yticklabels([r[2] for r in rows], fontsize=7)
    ax.set_ylim(-0.7, len(rows) - 0.3)
    _shade(ax)
    ax.set_title("(g) Figs. 13-14: '4742' detected, exact vs approximate")
    ax.set_xlabel("t (s)")

    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90, bbox_inches="tight")
    plt.close(fig)


# ---------------------------------------------------------------------------------------------- CLI


def report(seed: int, out_dir: Path, speed_mps: float = 12.0) -> dict:
    """Run one seed, write its PNG and JSON; returns the summary."""
    run = simulate(seed, speed_mps)
    res = analyse(run)
    summary = summarise(run, res)
    out_dir.mkdir(parents=True, exist_ok=True)
    plot(run, res, out_dir / f"weaving_seed{seed}.png")
    (out_dir / f"weaving_seed{seed}.json").write_text(json.dumps(summary, indent=1) + "\n")
    return summary


def seed_shares(n: int, speed_mps: float = 12.0) -> dict:
    """Over seeds 0..n-1: per setting, the share declared worrying after 31.5 s, and the shares where
    exact / approximate '4742' hold near the abrupt lane change."""
    settings = {"paper on truth": (load_profile("paper"), load_library("paper")),
                "paper": (load_profile("paper"), load_library("paper")),
                "default": (load_profile("default"), load_library("default"))}
    rows = [summarise(r, analyse(r, settings)) for r in (simulate(s, speed_mps) for s in range(n))]
    out = {}
    for name in SETTINGS:
        out[name] = {k: round(float(np.mean([r[name][k] for r in rows])), 3)
                     for k in ("worrying", "exact_4742_near_abrupt", "approx_4742_near_abrupt")}
    out["seeds"] = n
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.weaving_report",
                                description=__doc__.split("\n")[0])
    p.add_argument("--seed", type=int, default=0, help="scenario and noise seed (default 0)")
    p.add_argument("--out", type=Path, default=Path("out/weaving"), help="output directory")
    p.add_argument("--speed", type=float, default=12.0, help="weaving speed, m/s (default 12)")
    p.add_argument("--seeds", type=int, default=0, help="also report shares over seeds 0..N-1 (default 0)")
    args = p.parse_args(argv)
    if args.speed <= 0 or args.seeds < 0:
        p.error("need --speed > 0 and --seeds >= 0")
    summary = report(args.seed, args.out, args.speed)
    for name in SETTINGS:
        s = summary[name]
        print(f"{name:15s} worrying: {s['worrying']} (first at {s['first_worrying_s']}), "
              f"exact '4742' near 50 s: {s['exact_4742_near_abrupt']}, approximate: "
              f"{s['approx_4742_near_abrupt']} (holds at {s['approx_4742_share_elsewhere']} of the other "
              f"samples), lane-change symbols: {s['lane_change_symbols']}")
    print(f"report: {args.out / f'weaving_seed{args.seed}.png'}")
    if args.seeds:
        shares = seed_shares(args.seeds, args.speed)
        print(json.dumps(shares), file=sys.stdout)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
