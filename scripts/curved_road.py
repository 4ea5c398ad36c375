"""Issue 16's goals, measured: the shipped model on a curved road given in world coordinates.

Road-aligned windows of a simulated twin recording (held-out vehicles of `trajpred synth`'s
motorway) are wrapped onto circular arcs in closed form (this script's own transform, not the
service's), with a reference line sampled from the arc along the road's centre. The service's own
conversion (app/world.py, app/core/reference_line.py: the code POST /v1/predict runs, without the
HTTP around it) takes them back to the road frame, the model predicts, and the predictions go back
to the world. Measured, against the same windows given road-aligned:

- RMSE of the most probable trajectory at 1..5 s: in world metres, and mapped back onto the road
  frame by the exact inverse of the wrap (which isolates the conversion from the geometry: at
  offset d on a curve of radius R, road-frame metres are (1 + d / R) world metres);
- lane keepers (windows whose future stays in their lane): the predicted position's distance from
  the lane's centre line at 5 s, against constant velocity in world coordinates (the straight
  line the curve leaves), also on synthetic lane keepers driving exactly along lane centres.

    python scripts/curved_road.py                                   # the twin's motorway, 6,000 windows
    python scripts/curved_road.py --radii 500 750 1000 --spacings 2 10 25

A measurement, not a test: it prints a markdown report and fails on nothing.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from app import world  # noqa: E402
from app.core import contract, reference_line  # noqa: E402
from app.core import road as road_geometry  # noqa: E402
from app.predictor import Predictions, Predictor  # noqa: E402
from app.schemas import Road  # noqa: E402
from benchmarks.arc import arc_road, arc_world  # noqa: E402

S_START_M = 30.0
"""Every window is moved along the road so that its history starts here on the reference line
(the model sees only speeds and accelerations along it): one line serves all windows."""
HORIZONS_S = (1.0, 2.0, 3.0, 4.0, 5.0)


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--model-dir", type=Path, default=ROOT / "model_store" / "dual_lstm" / "5")
    p.add_argument("--data", default=str(ROOT / "data" / "twin" / "sumo-motorway-free.txt"))
    p.add_argument("--windows", type=int, default=6000, help="windows sampled from the test vehicles")
    p.add_argument("--radii", type=float, nargs="+", default=[500.0, 1000.0], help="curve radii, m")
    p.add_argument("--spacings", type=float, nargs="+", default=[2.0], help="reference line spacing, m")
    p.add_argument("--seed", type=int, default=0)
    return p.parse_args(argv)


# The wrap, in closed form --------------------------------------------------------------------------


# Data ----------------------------------------------------------------------------------------------


def test_windows(data: str, n: int, seed: int):
    """(windows, markings): a sample of n windows of the recording's held-out vehicles, every
    lane-change window among them and the rest drawn at random."""
    from training.data.labels import find_all_lane_changes
    from training.data.sources import read_recordings
    from training.data.windows import build_windows, split_by_vehicle

    recordings = read_recordings([data])
    events = find_all_lane_changes(recordings)
    windows = split_by_vehicle(build_windows(recordings, events=events), seed=0)["test"]
    changing = np.flatnonzero(windows.intention != contract.KEEP)
    keeping = np.flatnonzero(windows.intention == contract.KEEP)
    rng = np.random.default_rng(seed)
    take = min(keeping.size, max(0, n - changing.size))
    picked = np.sort(np.concatenate([changing, rng.choice(keeping, take, replace=False)]))
    (markings,) = {tuple(m) for m in windows.roads}
    return windows.subset(picked), np.asarray(markings, dtype=np.float64)


# Predictions ---------------------------------------------------------------------------------------


def best(p: Predictions) -> tuple[np.ndarray, np.ndarray]:
    rows = np.arange(len(p.probabilities))
    k = p.best
    return p.mode_x[rows, k], p.mode_y[rows, k]


def rmse_at(px, py, tx, ty) -> list[float]:
    """RMSE (m) of predicted against true positions (N, H) at HORIZONS_S."""
    err = (px - tx) ** 2 + (py - ty) ** 2
    return [float(np.sqrt(err[:, round(h / contract.DT_S) - 1].mean())) for h in HORIZONS_S]


def predict_in_world(predictor: Predictor, wx, wy, line: list[list[float]], markings: np.ndarray):
    """The service's path without HTTP: road checked, histories converted (refused windows left
    out: (kept mask)), predicted, answered in world coordinates. -> (kept (N,), Predictions)."""
    road = world.check_road(Road(reference_line=line, lane_markings=markings.tolist()), predictor.default_markings)
    points = road.line.to_road(wx, wy)
    kept = np.all(points.status == reference_line.INSIDE, axis=1)
    kept &= ~np.any(road_geometry.off_road(np.nan_to_num(points.d), road.markings), axis=1)
    out = predictor.predict(points.d[kept], points.s[kept], road.markings)
    return kept, world.predictions_to_world(road, out)


def lane_deviation_5s(d_pred, d_last, markings: np.ndarray) -> np.ndarray:
    """|lateral distance| (m) at 5 s from the centre of the lane the vehicle was in at its last
    observed step; d_pred, d_last in the road frame (N,)."""
    lane = np.clip(np.searchsorted(markings, d_last, side="right") - 1, 0, markings.size - 2)
    centre = 0.5 * (markings[lane] + markings[lane + 1])
    return np.abs(d_pred - centre)


def table_row(frame: str, curve: str, spacing: str, n: int, rmse: list[float], lc: float, ratio: float) -> str:
    """One row of the RMSE table."""
    at = " / ".join(f"{v:.2f}" for v in rmse)
    return f"| {frame} | {curve} | {spacing} | {n:,} | {at} | {lc:.2f} | {ratio:.4f} |"


def summary(dev: np.ndarray) -> str:
    return (
        f"median {np.median(dev):.2f} m, mean {dev.mean():.2f} m, p90 {np.percentile(dev, 90):.2f} m, "
        f"< 0.5 m: {100 * (dev < 0.5).mean():.0f} %"
    )


def main(argv: list[str] | None = None) -> int:
    from training.baselines import constant_velocity

    args = parse_args(argv)
    started = time.monotonic()
    predictor = Predictor(args.model_dir)
    windows, road_markings = test_windows(args.data, args.windows, args.seed)
    centre = 0.5 * (road_markings[0] + road_markings[-1])
    markings = road_markings - centre  # the reference line runs along the road's centre
    shift = (windows.y_hist[:, :1] - S_START_M).copy()
    s_hist, s_fut = windows.y_hist - shift, windows.y_fut - shift
    d_hist, d_fut = windows.x_hist - centre, windows.x_fut - centre
    line_end = float(max(s_hist.max(), s_fut.max())) + 50.0
    changing = windows.intention != contract.KEEP
    # Lane keepers: keep-labelled windows whose whole future stays in the last observed lane.
    lane = np.clip(np.searchsorted(markings, d_hist[:, -1], side="right") - 1, 0, markings.size - 2)
    keeper = (~changing) & np.all((d_fut > markings[lane, None]) & (d_fut < markings[lane + 1, None]), axis=1)

    flat = predictor.predict(d_hist, s_hist, markings)
    fx, fy = best(flat)
    print(f"# Curved road in world coordinates: {args.model_dir.relative_to(ROOT)}\n")
    print(f"Windows: {len(windows):,} of the test vehicles of `{Path(args.data).name}` ({changing.sum():,} lane-change")
    print(f"windows, {keeper.sum():,} lane keepers); reference line along the road's centre, markings {markings}.\n")
    print("| frame | curve | line spacing | windows | RMSE 1/2/3/4/5 s (m) | lane-change windows, 5 s | ratio at 5 s |")
    print("|---|---|---|---:|---|---:|---:|")
    flat_rmse = rmse_at(fx, fy, d_fut, s_fut)
    flat_lc = rmse_at(fx[changing], fy[changing], d_fut[changing], s_fut[changing])[-1]
    print(table_row("road-aligned", "straight", "—", len(windows), flat_rmse, flat_lc, 1.0))

    keep_rows = []
    for radius in args.radii:
        for left in (True, False):
            curve = f"{'left' if left else 'right'}, R {radius:g} m"
            wx, wy = arc_world(s_hist, d_hist, radius, left)
            tx, ty = arc_world(s_fut, d_fut, radius, left)
            for spacing in args.spacings:
                s_line = np.arange(0.0, line_end + spacing, spacing)
                lx, ly = arc_world(s_line, np.zeros_like(s_line), radius, left)
                kept, out = predict_in_world(predictor, wx, wy, np.c_[lx, ly].tolist(), markings)
                px, py = best(out)
                lc = changing[kept]
                w_rmse = rmse_at(px, py, tx[kept], ty[kept])
                w_lc = rmse_at(px[lc], py[lc], tx[kept][lc], ty[kept][lc])[-1]
                ref = rmse_at(fx[kept], fy[kept], d_fut[kept], s_fut[kept])[-1]
                n, sp = int(kept.sum()), f"{spacing:g} m"
                print(table_row("world, world metres", curve, sp, n, w_rmse, w_lc, w_rmse[-1] / ref))
                us, ud = arc_road(px, py, radius, left)  # back onto the road frame, exactly
                b_rmse = rmse_at(ud, us, d_fut[kept], s_fut[kept])
                b_lc = rmse_at(ud[lc], us[lc], d_fut[kept][lc], s_fut[kept][lc])[-1]
                print(table_row("world, mapped back", curve, sp, n, b_rmse, b_lc, b_rmse[-1] / ref))
                if spacing == args.spacings[0]:
                    k = keeper[kept]
                    model = lane_deviation_5s(ud[k][:, -1], d_hist[kept][k][:, -1], markings)
                    cvx, cvy = constant_velocity(wx[kept][k], wy[kept][k])
                    _, cvd = arc_road(cvx[:, -1], cvy[:, -1], radius, left)
                    cv = lane_deviation_5s(cvd, d_hist[kept][k][:, -1], markings)
                    keep_rows.append((curve, int(k.sum()), model, cv))

    flat_keep = lane_deviation_5s(fx[keeper][:, -1], d_hist[keeper][:, -1], markings)
    print("\nLane keepers' distance from their lane's centre line at 5 s (the goal: < 0.5 m where constant")
    print("velocity in world coordinates leaves the lane, > half a lane, 1.88 m):\n")
    print(
        "| curve | lane keepers | model, world coordinates | constant velocity in world coordinates | CV out of lane |"
    )
    print("|---|---:|---|---|---:|")
    print(f"| straight (road-aligned) | {keeper.sum():,} | {summary(flat_keep)} | — | — |")
    for curve, n, model, cv in keep_rows:
        print(f"| {curve} | {n:,} | {summary(model)} | {summary(cv)} | {100 * (cv > 1.875).mean():.0f} % |")

    print("\nSynthetic lane keepers on the lane centres (25 m/s, each lane, 0 / 0.3 m right of the centre):\n")
    print("| curve | lane | offset | model: distance from the centre line at 5 s | constant velocity |")
    print("|---|---:|---:|---:|---:|")
    k = np.arange(contract.HISTORY_STEPS) * contract.DT_S
    for radius in args.radii:
        for left in (True, False):
            s_line = np.arange(0.0, 600.0, args.spacings[0])
            lx, ly = arc_world(s_line, np.zeros_like(s_line), radius, left)
            for lane_i in range(markings.size - 1):
                for offset in (0.0, 0.3):
                    d = np.full((1, k.size), 0.5 * (markings[lane_i] + markings[lane_i + 1]) + offset)
                    s = 60.0 + 25.0 * k[None, :]
                    wx, wy = arc_world(s, d, radius, left)
                    _, out = predict_in_world(predictor, wx, wy, np.c_[lx, ly].tolist(), markings)
                    px, py = best(out)
                    _, pd = arc_road(px[:, -1], py[:, -1], radius, left)
                    cvx, cvy = constant_velocity(wx, wy)
                    _, cvd = arc_road(cvx[:, -1], cvy[:, -1], radius, left)
                    dev = lane_deviation_5s(pd, d[:, -1], markings)[0]
                    cv = lane_deviation_5s(cvd, d[:, -1], markings)[0]
                    side = "left" if left else "right"
                    print(f"| {side}, R {radius:g} m | {lane_i} | {offset:g} m | {dev:.3f} m | {cv:.2f} m |")
    print(f"\n({time.monotonic() - started:.0f} s; `python {' '.join(['scripts/curved_road.py', *sys.argv[1:]])}`)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
