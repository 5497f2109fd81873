#!/usr/bin/env python3
"""score_markers.py DIR CSV [--gate 4] - scores a detections CSV (frame, order, x_px, y_px, area)
against DIR/gt.csv with the metric of tests/tools/peer_markers_opencv.py (one-to-one
Hungarian matching within the gate against visible markers; detections near hidden markers are
not false positives; a frame is ordered when its matched ids form one monotonic run). The
markers benchmark scores florarch's and the peer's output with this one script, and checks it
against the peer's own figures on the peer's output. Prints one JSON line."""
import argparse, csv, json, os
import numpy as np
from scipy.optimize import linear_sum_assignment

ap = argparse.ArgumentParser(); ap.add_argument("dir"); ap.add_argument("csv")
ap.add_argument("--gate", type=float, default=4.0); a = ap.parse_args()
gt, det = {}, {}
for r in csv.DictReader(open(os.path.join(a.dir, "gt.csv"))):
    gt.setdefault(int(r["frame"]), []).append((int(r["marker_id"]), float(r["x_px"]), float(r["y_px"]), int(r["visible"])))
for r in csv.DictReader(open(a.csv)):
    det.setdefault(int(r["frame"]), []).append((int(r["order"]), float(r["x_px"]), float(r["y_px"])))
errs, missed, fp, order_ok = [], 0, 0, 0
for f in sorted(gt):
    c = np.array([(x, y) for _, x, y in sorted(det.get(f, []))], float).reshape(-1, 2)
    g = np.array(gt[f], float).reshape(-1, 4); vis, hid = g[g[:, 3] == 1], g[g[:, 3] == 0]
    d = np.hypot(c[:, None, 0] - vis[None, :, 1], c[:, None, 1] - vis[None, :, 2])
    ri, ci = linear_sum_assignment(np.where(d < a.gate, d, 1e6)) if d.size else ([], [])
    ok = [(r, k) for r, k in zip(ri, ci) if d[r, k] < a.gate]
    errs += [d[r, k] for r, k in ok]; missed += len(vis) - len(ok)
    un = np.setdiff1d(np.arange(len(c)), [r for r, _ in ok]).astype(int)
    if len(un) and len(hid):
        near = np.hypot(c[un, None, 0] - hid[None, :, 1], c[un, None, 1] - hid[None, :, 2]).min(1) < a.gate
        un = un[~near]
    fp += len(un)
    steps = np.diff(vis[[k for _, k in sorted(ok)], 0])
    order_ok += int(len(steps) < 1 or (steps > 0).all() or (steps < 0).all())
e = np.array(errs) if errs else np.array([np.nan])
print(json.dumps(dict(frames=len(gt), matched=len(errs), missed=missed, false_positives=fp,
                      mean_err_px=round(float(e.mean()), 4), p95_err_px=round(float(np.percentile(e, 95)), 4),
                      max_err_px=round(float(e.max()), 4), order_ok_frames=order_ok)))
