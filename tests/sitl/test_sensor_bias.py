"""Named sensor profiles (``--noise eo-lrf``) and the geolocation bias (sitl.sensor_bias, applied in
sitl.sensor_process): the walk's statistics and determinism, the shifted placement, bias off unchanged,
the CLI and the run's meta.json."""

from __future__ import annotations

import csv
import json
import math
import socket
from pathlib import Path

import numpy as np
import pytest

from payload.maths.measurement import spherical_to_ground
from sitl.cli import build_parser, main, run_config_from_args
from sitl.clock import SimClock
from sitl.flight import OrbitFlight
from sitl.gimbal import FixedPointing, Gimbal
from sitl.run import RunConfig
from sitl.sensor_bias import (
    BIAS_STREAM,
    BLOCK_KNOTS,
    DEFAULT_BIAS,
    BiasParams,
    GaussMarkovWalk,
    UavBias,
    gauss_markov_phi,
)
from sitl.sensor_model import (
    EO_LRF_NOISE,
    NO_NOISE,
    NOISE_PROFILES,
    PAPER_NOISE,
    SensorModel,
    profile_noise,
    scan,
)
from sitl.sensor_process import EmulatedPose, SensorConfig, UavSensor, canonical_spherical
from sitl.traffic.scenarios import build_scenario
from sitl.traffic.sumo_fcd import read_sumo_fcd

FIXTURE = Path(__file__).resolve().parents[1] / "data" / "sumo_fcd_small.xml"
EARTH = FixedPointing(0.0, 0.0, yaw_in_earth_frame=True)  # sensor frame == NED (the paper's)
ORBIT = ((200.0, -20.0), 300.0, 25.0, 400.0)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def sensor(traffic, *, noise=NO_NOISE, bias=None, seed=0, uav_id=1, rate_hz=2.0, reported=PAPER_NOISE[0],
           **model):
    clock = SimClock(manual=True)
    cfg = SensorConfig(uav_id=uav_id, rate_hz=rate_hz, seed=seed, model=SensorModel(noise=noise, **model),
                       reported_noise=reported, bias=bias)
    return UavSensor(cfg, traffic, EmulatedPose(OrbitFlight(*ORBIT), Gimbal(EARTH), clock)), clock


def scans_until(s: UavSensor, clock: SimClock, until_s: float):
    out = []
    while clock.now_s() < until_s:
        clock.step(0.25)
        out += s.due(clock.now_s())
    return out


def truth_xy(traffic, ids, t_s):
    st = traffic.state_at(t_s)
    where = {v: i for i, v in enumerate(st.vehicle_ids)}
    return np.array([st.pos[where[v]] for v in ids]).reshape(-1, 2)


# --- profiles -------------------------------------------------------------------------------------------
def test_profiles_table_and_lookup():
    assert NOISE_PROFILES["paper"] == PAPER_NOISE
    assert (EO_LRF_NOISE.sigma_range_m, EO_LRF_NOISE.sigma_azimuth_rad) == (1.0, 0.5e-3)
    assert EO_LRF_NOISE.sigma_elevation_rad == 0.5e-3
    assert [profile_noise("eo-lrf", i) for i in range(4)] == [EO_LRF_NOISE] * 4  # every UAV the same
    assert [profile_noise("paper", i) for i in range(3)] == [PAPER_NOISE[0], PAPER_NOISE[1], PAPER_NOISE[0]]
    with pytest.raises(ValueError, match="noise='lidar'"):
        profile_noise("lidar", 0)
    with pytest.raises(ValueError, match="noise='lidar'"):
        RunConfig(noise="lidar")


def test_eo_lrf_sigmas_are_applied_and_reach_the_detection_batch():
    traffic, _ = read_sumo_fcd(FIXTURE)
    cfg = RunConfig(noise="eo-lrf", uavs=2)
    for i in range(2):
        model, reported = cfg.sensor_model(i)
        assert model.noise == reported == EO_LRF_NOISE
        s, clock = sensor(traffic, noise=model.noise, reported=reported, uav_id=i + 1)
        got = scans_until(s, clock, 3.0)
        assert got and all(len(sc.batch) > 0 for sc in got)
        for sc in got:
            b = sc.batch
            assert np.all(b.sigma_range_m == 1.0)
            assert np.all(b.sigma_azimuth_rad == 0.5e-3) and np.all(b.sigma_elevation_rad == 0.5e-3)
    # and the paper profile is still per UAV
    assert RunConfig(noise="paper").sensor_model(1) == (RunConfig().sensor_model(1)[0], PAPER_NOISE[1])


def test_cli_parses_noise_profiles_and_bias_flags():
    ap = build_parser()
    cfg = run_config_from_args(ap.parse_args(["run", "--noise", "eo-lrf"]))
    assert cfg.noise == "eo-lrf" and cfg.bias is False and cfg.bias_params() is None
    assert run_config_from_args(ap.parse_args(["run"])).noise == "paper"
    cfg = run_config_from_args(
        ap.parse_args(["run", "--bias", "on", "--bias-nav-m", "2.5", "--bias-nav-tau-s", "30",
                       "--bias-att-mrad", "0.2"])
    )
    assert cfg.bias is True
    assert cfg.bias_params() == BiasParams(nav_sigma_m=2.5, nav_tau_s=30.0, attitude_sigma_rad=0.2e-3)
    assert run_config_from_args(ap.parse_args(["run", "--bias", "on"])).bias_params() == DEFAULT_BIAS


@pytest.mark.parametrize(
    ("args", "field"),
    [
        (["--noise", "lidar"], "lidar"),
        (["--bias", "maybe"], "maybe"),
        (["--bias", "on", "--bias-nav-tau-s", "0"], "bias_nav_tau_s"),
        (["--bias-att-mrad", "-1"], "bias_att_mrad"),
    ],
)
def test_bad_profile_or_bias_arguments_exit_2_naming_the_field(args, field, capsys):
    try:
        rc = main(["run", "--base-port", "0", "--no-udp", "--zenoh-listen", f"tcp/127.0.0.1:{free_port()}",
                   *args])
    except SystemExit as ex:  # argparse's own type errors exit 2 too
        rc = ex.code
    assert rc == 2
    assert field in capsys.readouterr().err


def test_help_documents_the_profiles_and_the_bias(capsys):
    with pytest.raises(SystemExit):
        main(["run", "--help"])
    out = capsys.readouterr().out
    for flag in ("eo-lrf", "--bias", "--bias-nav-m", "--bias-nav-tau-s", "--bias-att-mrad"):
        assert flag in out


# --- the walk -------------------------------------------------------------------------------------------
def test_walk_has_the_stationary_std_and_correlation_time_it_is_given():
    sigma, tau = 1.5, 60.0
    w = GaussMarkovWalk(sigma, tau, [11, 3], dims=3, step_s=1.0)
    x = w.knots(0, 2**19)  # ~8700 time constants, 3 axes
    assert x.shape == (2**19, 3)
    assert np.abs(x.mean(axis=0)).max() < 0.15 * sigma
    assert x.std(axis=0).mean() == pytest.approx(sigma, rel=0.05)
    xc = x - x.mean(axis=0)
    for lag_s in (30, 60, 120):
        rho = (xc[:-lag_s] * xc[lag_s:]).mean(axis=0) / xc.var(axis=0)
        assert rho.mean() == pytest.approx(math.exp(-lag_s / tau), abs=0.03)
        assert -lag_s / math.log(rho.mean()) == pytest.approx(tau, rel=0.1)
    lag1 = (xc[:-1] * xc[1:]).mean(axis=0) / xc.var(axis=0)
    assert lag1.mean() == pytest.approx(gauss_markov_phi(1.0, tau), abs=2e-3)


def test_walk_is_stationary_from_time_zero_across_seeds():
    sigma = 1.5
    b0 = np.array([GaussMarkovWalk(sigma, 60.0, [s]).at(0.0) for s in range(1500)])
    b1 = np.array([GaussMarkovWalk(sigma, 60.0, [s]).at(2500.25) for s in range(1500)])
    for b in (b0, b1):
        assert b.std(axis=0).mean() == pytest.approx(sigma, rel=0.06)
    # 2500 s apart: uncorrelated
    assert abs(np.corrcoef(b0.ravel(), b1.ravel())[0, 1]) < 0.06


def test_walk_value_at_a_time_does_not_depend_on_how_often_or_in_what_order_it_was_asked():
    seed = [5, 2, BIAS_STREAM, 1]
    dense = GaussMarkovWalk(1.5, 60.0, seed)
    times = [k * 0.1 for k in range(31 * BLOCK_KNOTS)]  # every 0.1 s over 3 blocks and a bit
    every = [dense.at(t) for t in times]
    sparse = GaussMarkovWalk(1.5, 60.0, seed)
    picks = [29007, 123, 10240, 20485, 0, 10239, 31]  # out of order, across blocks, never asked before
    for i in picks:
        assert np.array_equal(sparse.at(times[i]), every[i])
        assert np.array_equal(dense.at(times[i]), every[i])  # asking again changes nothing
    assert np.array_equal(sparse.at(2048.05), dense.at(2048.05))
    # knots bit for bit, and the interpolation between them
    assert np.array_equal(sparse.knots(1020, 1030), np.array([dense.knot(k) for k in range(1020, 1030)]))
    a, b = dense.knot(12), dense.knot(13)
    assert np.allclose(every[123], a + 0.3 * (b - a), rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="t_s"):
        dense.at(-1.0)


def test_walk_recursion_is_the_documented_equation():
    w = GaussMarkovWalk(2.0, 40.0, [9], dims=2, step_s=0.5)
    phi = math.exp(-0.5 / 40.0)
    x = w.knots(0, 1500)
    # b_{k+1} = phi b_k + sqrt(1 - phi^2) sigma w_k: the innovations are white with unit variance
    innov = (x[1:] - phi * x[:-1]) / (math.sqrt(1 - phi**2) * 2.0)
    assert innov.std() == pytest.approx(1.0, rel=0.05)
    assert abs(np.corrcoef(innov[:-1].ravel(), innov[1:].ravel())[0, 1]) < 0.06


def test_uav_bias_seeding_and_attitude_bias_std():
    a = UavBias(DEFAULT_BIAS, 3, 1)
    assert a.attitude_bias_rad == UavBias(DEFAULT_BIAS, 3, 1).attitude_bias_rad
    assert np.array_equal(a.nav_bias_enu(77.7), UavBias(DEFAULT_BIAS, 3, 1).nav_bias_enu(77.7))
    assert a.attitude_bias_rad != UavBias(DEFAULT_BIAS, 3, 2).attitude_bias_rad  # per UAV
    assert a.attitude_bias_rad != UavBias(DEFAULT_BIAS, 4, 1).attitude_bias_rad  # per seed
    att = np.array([UavBias(DEFAULT_BIAS, s, u).attitude_bias_rad for s in range(400) for u in (1, 2, 3)])
    assert att.std(axis=0).mean() == pytest.approx(1e-3, rel=0.06)
    off = UavBias(BiasParams(nav_sigma_m=0.0, attitude_sigma_rad=0.0), 3, 1)
    assert off.attitude_bias_rad == (0.0, 0.0) and not off.nav_bias_enu(100.0).any()
    with pytest.raises(ValueError, match="nav_tau_s"):
        BiasParams(nav_tau_s=0.0)


# --- applied in the sensor ------------------------------------------------------------------------------
def test_bias_off_is_the_plain_scan_bit_for_bit():
    """With bias None the sensor's scans are exactly sitl.sensor_model.scan from the reported pose with the
    noise stream (seed, uav_id, sensor_id): the code path of before the bias."""
    traffic = build_scenario("town", 1, n_vehicles=15)
    model = dict(detection_probability=0.8, clutter_density_per_km2=2.0, max_range_m=1500.0)
    s, clock = sensor(traffic, noise=PAPER_NOISE[0], seed=4, **model)
    got = scans_until(s, clock, 20.0)
    rng = np.random.default_rng([4, 1, 0])
    flight = OrbitFlight(*ORBIT)
    for sc in got:
        assert sc.nav_bias_enu is None and sc.attitude_bias_rad is None
        st = traffic.state_at(sc.t_scan_s)
        det = scan(sc.t_scan_s, st.vehicle_ids, st.pos, flight.pose(sc.t_scan_s).pos_enu,
                   SensorModel(noise=PAPER_NOISE[0], **model), rng, sc.pose.sensor_to_enu)
        r, az, el = canonical_spherical(det.range_m, det.azimuth_rad, det.elevation_rad)
        assert np.array_equal(sc.batch.range_m, r) and np.array_equal(sc.batch.azimuth_rad, az)
        assert np.array_equal(sc.batch.elevation_rad, el)
    assert sum(len(sc.batch) for sc in got) > 100


def test_bias_does_not_change_the_noise_draws():
    traffic, _ = read_sumo_fcd(FIXTURE)
    no_att = BiasParams(attitude_sigma_rad=0.0)
    noisy_b, c1 = sensor(traffic, noise=PAPER_NOISE[0], bias=no_att, seed=2)
    clean_b, c2 = sensor(traffic, noise=NO_NOISE, bias=no_att, seed=2)
    noisy, c3 = sensor(traffic, noise=PAPER_NOISE[0], seed=2)
    clean, c4 = sensor(traffic, noise=NO_NOISE, seed=2)
    runs = [scans_until(s, c, 10.0) for s, c in ((noisy_b, c1), (clean_b, c2), (noisy, c3), (clean, c4))]
    for a, b, c, d in zip(*runs, strict=True):
        order = [np.argsort(x.detections.vehicle_ids) for x in (a, b, c, d)]
        e_bias = a.batch.range_m[order[0]] - b.batch.range_m[order[1]]
        e_plain = c.batch.range_m[order[2]] - d.batch.range_m[order[3]]
        assert np.allclose(e_bias, e_plain, rtol=0, atol=1e-9)  # the same range noise draws
    assert np.array_equal(noisy_b.rng.random(4), noisy.rng.random(4))  # the noise stream is where it was


def test_bias_on_noise_off_places_targets_off_by_the_nav_bias_and_off_is_exact():
    traffic, _ = read_sumo_fcd(FIXTURE)
    flight = OrbitFlight(*ORBIT)

    def placed(s, clock):
        out = []
        for sc in scans_until(s, clock, 30.0):
            b = sc.batch
            off, _ = spherical_to_ground(b.range_m, b.azimuth_rad, b.elevation_rad, 0.0, 0.0, 0.0,
                                         method="linearised")
            reported = flight.pose(sc.t_scan_s).pos_enu  # what the payload uses
            assert np.array_equal(sc.pose.pos_enu, reported)  # the recorded pose is the reported one
            out.append((sc, reported[:2] + off, truth_xy(traffic, sc.detections.vehicle_ids, sc.traffic_t_s)))
        return out

    for _, xy, truth in placed(*sensor(traffic)):  # bias off: exact
        assert np.abs(xy - truth).max() < 1e-6
    # navigation bias alone: placed = truth - b_xy exactly
    nav_only = BiasParams(nav_sigma_m=3.0, nav_tau_s=20.0, attitude_sigma_rad=0.0)
    biases = []
    for sc, xy, truth in placed(*sensor(traffic, bias=nav_only, seed=7)):
        b = sc.nav_bias_enu
        assert sc.attitude_bias_rad == (0.0, 0.0)
        assert np.abs(xy - (truth - b[:2])).max() < 1e-6
        biases.append(b)
    biases = np.array(biases)
    assert np.abs(biases[:, :2]).max() > 0.5  # a bias that shows
    assert np.ptp(biases, axis=0).min() > 0.1  # and that varies over the 30 s
    # with the attitude bias too: plus its ground effect, to first order
    #   dx = R (cos el cos az d_az - sin el sin az d_el), dy = R (-cos el sin az d_az - sin el cos az d_el)
    both = BiasParams(nav_sigma_m=3.0, nav_tau_s=20.0, attitude_sigma_rad=2e-3)
    largest = 0.0
    for sc, xy, truth in placed(*sensor(traffic, bias=both, seed=7)):
        d_az, d_el = sc.attitude_bias_rad
        b = sc.nav_bias_enu
        true_pos = flight.pose(sc.t_scan_s).pos_enu + b
        d = np.column_stack([truth, np.zeros(len(truth))]) - true_pos
        R = np.linalg.norm(d, axis=1)
        az, el = np.arctan2(d[:, 0], d[:, 1]), np.arcsin(d[:, 2] / R)
        ground = np.column_stack([
            R * (np.cos(el) * np.cos(az) * d_az - np.sin(el) * np.sin(az) * d_el),
            R * (-np.cos(el) * np.sin(az) * d_az - np.sin(el) * np.cos(az) * d_el),
        ])
        assert np.abs(xy - (truth - b[:2] + ground)).max() < 0.02
        largest = max(largest, float(np.abs(ground).max()))
    assert largest > 0.3  # the attitude bias's effect is well above the tolerance


def test_bias_is_the_same_whatever_the_scan_rate():
    traffic, _ = read_sumo_fcd(FIXTURE)
    slow = {sc.t_scan_s: sc for sc in scans_until(*sensor(traffic, bias=DEFAULT_BIAS, seed=1), 20.0)}
    fast = {sc.t_scan_s: sc for sc in scans_until(*sensor(traffic, bias=DEFAULT_BIAS, seed=1, rate_hz=10.0),
                                                  20.0)}
    common = sorted(set(slow) & set(fast))
    assert len(common) >= 39
    for t in common:
        assert np.array_equal(slow[t].nav_bias_enu, fast[t].nav_bias_enu)
        assert slow[t].attitude_bias_rad == fast[t].attitude_bias_rad
        assert np.array_equal(slow[t].nav_bias_enu, UavBias(DEFAULT_BIAS, 1, 1).nav_bias_enu(t))


def test_run_records_the_bias_in_meta_and_bias_off_records_none(tmp_path, capsys):
    def run(rec, *extra):
        rc = main(["run", "--scenario", "paper", "--uavs", "2", "--speedup", "50", "--duration", "3",
                   "--noise", "off", "--base-port", "0", "--no-udp", "--zenoh-listen",
                   f"tcp/127.0.0.1:{free_port()}", "--record", str(rec), "--seed", "3", *extra])
        assert rc == 0, capsys.readouterr().err
        with (rec / "detections.csv").open() as fh:
            rows = list(csv.DictReader(fh))
        return json.loads((rec / "meta.json").read_text()), rows

    meta_off, rows_off = run(tmp_path / "off")
    assert "bias" not in meta_off and all("bias" not in u for u in meta_off["uavs"])
    meta_on, rows_on = run(tmp_path / "on", "--bias", "on", "--bias-att-mrad", "0")
    assert meta_on["bias"] == {**DEFAULT_BIAS.as_dict(), "attitude_sigma_rad": 0.0}
    for u in meta_on["uavs"]:
        ub = u["bias"]
        assert ub["seed_key"] == [3, u["uav_id"], BIAS_STREAM] and ub["attitude_bias_rad"] == [0.0, 0.0]
        assert ub["nav_bias_columns"] == ["seq", "t_s", "x", "y", "z"]
        log = {int(r[0]): r for r in ub["nav_bias_per_scan"]}
        assert sorted(log) == list(range(6))  # scans 0 .. 2.5 s
        ref = UavBias(BiasParams(attitude_sigma_rad=0.0), 3, u["uav_id"])
        for seq, row in log.items():
            assert row[4] == ref.nav_bias_enu(seq * 0.5)[2] != 0.0
    # the same scans were taken (the UAVs' rows may interleave differently), the detections moved
    on = {(r["uav_id"], r["seq"], r["vehicle_id"]): float(r["range_m"]) for r in rows_on}
    off = {(r["uav_id"], r["seq"], r["vehicle_id"]): float(r["range_m"]) for r in rows_off}
    assert sorted(on) == sorted(off) and len(on) == len(rows_on) == 12  # 2 UAVs x 6 scans x 1 car
    assert all(0.0 < abs(on[k] - off[k]) < 20.0 for k in on)
