"""Window study, step 1: per sample of a simulated balls data set, the CBW contrast curve against the ground truth
(how side-on the rings are, how many are in view) and HATS features of 12 windows (CBW, random, full, five fixed
positions, truth-chosen best and worst, fewest and most events).

Usage: python features.py BALLS.h5 [LIMIT]  -> BALLS.h5.stats.json, BALLS.h5.feats.npz. Only for data sets made by
`evsort dataset make` in one round (the truth is re-planned from the batch seeds).
"""
import json
import math
import sys
import time

import numpy as np

from evsort.datasets.make import SCENES, _plan_round
from evsort.datasets.objects_h5 import ObjectDataset
from evsort.datasets.synthetic import render as R
from evsort.datasets.synthetic import simulate
from evsort.plugins.classifiers import inputs
from evsort.plugins.windows import contrast_curve, sample_span

path = sys.argv[1]
limit = int(sys.argv[2]) if len(sys.argv) > 2 else 0
ds = ObjectDataset(path)
gen = ds.generator
spec = SCENES[gen["scene"]]
w, h = gen["sensor_size"]
common = dict(width=w, height=h, span=gen["span"], min_events=gen["min_events"],
              simulate_params=tuple(sorted(gen["simulate_params"].items())))
jobs = _plan_round(spec, dict(gen["class_counts"]), gen["seed"], 0, gen["batch_objects"], **common)
rows = {}
for job in jobs:
    rec = simulate(scene=job.scene, objects=len(job.labels), seed=job.seed, width=w, height=h,
                   labels=list(job.labels), **gen["simulate_params"])
    for o in rec.plan.objects:
        rows[(f"synthetic:{job.scene}:seed={job.seed}", o.id)] = (o.row, o.label)


def _rotate_z(row, a, t):
    """z (towards camera) component of body vector a in camera coordinates at times t: R(theta) a."""
    th = row[R.P_PHASE] + row[R.P_OMEGA] * (np.asarray(t, float) - row[R.P_T0]) * 1e-6
    k = row[R.P_KX:R.P_KZ + 1]
    c, s = np.cos(th), np.sin(th)
    kxa = np.cross(k, a)
    return a[2] * c + kxa[2] * s + k[2] * (k @ a) * (1 - c)


def ring_geometry(row, t, thr=0.5):
    """Per window time: legibility (1 - |axis_z| of the worst-placed ring: 1 = every ring seen side-on across
    the disc) and how many rings reach n_z > thr somewhere (seen, not only at the grazing limb)."""
    n = int(row[R.P_NRINGS])
    great = row[R.P_RING_GREAT] != 0
    leg = np.full(len(t), 0.5)
    cnt = np.zeros(len(t), np.int64)
    for j in range(n):
        a = row[R.P_RING_AXES + 3 * j:R.P_RING_AXES + 3 * j + 3] if great else row[R.P_RAX:R.P_RAZ + 1]
        az = _rotate_z(row, a, t)
        c = row[R.P_RC0 + j]
        mz = c * az + math.sqrt(max(1 - c * c, 0)) * np.sqrt(np.clip(1 - az * az, 0, 1))
        cnt += (mz > thr).astype(np.int64)
        leg = (1 - np.abs(az)) if j == 0 else np.minimum(leg, 1 - np.abs(az))
    return leg, cnt


T = 2500
FR = [0.05, 0.25, 0.5, 0.75, 0.95]
kinds = ["cbw", "random", "full"] + [f"f{f}" for f in FR] + ["oracle", "worst", "minev", "maxev"]
hspec = inputs.default_spec(ds.roi_size, "hats", "cbw")
rspec = inputs.default_spec(ds.roi_size, "hats", "random")
feats = {k: [] for k in kinds}
stats = []
n = len(ds) if not limit else min(limit, len(ds))
idx = np.arange(n)
t0 = time.process_time()
for i in idx:
    smp = ds[int(i)]
    row, lab = rows[(smp.source, smp.object_id)]
    assert lab == ds.class_names[ds.labels[i]]
    a, b = sample_span(smp)
    starts, con = contrast_curve(smp.events, (a, b), window_us=T, rho=1, step_us=50)
    ev_t = smp.events.t
    nev = np.searchsorted(ev_t, starts + T) - np.searchsorted(ev_t, starts)
    legib, vis = ring_geometry(row, starts + T / 2)
    j_cbw = int(np.argmax(con))
    win = {
        "cbw": (int(starts[j_cbw]), int(starts[j_cbw]) + T),
        "random": inputs.window_span(smp, rspec["window"]),
        "full": (a, b),
        "oracle": (int(starts[np.argmax(legib)]), int(starts[np.argmax(legib)]) + T),
        "worst": (int(starts[np.argmin(legib)]), int(starts[np.argmin(legib)]) + T),
        "minev": (int(starts[np.argmin(nev)]), int(starts[np.argmin(nev)]) + T),
        "maxev": (int(starts[np.argmax(nev)]), int(starts[np.argmax(nev)]) + T),
    }
    for f in FR:
        s0 = int(starts[int(round(f * (len(starts) - 1)))])
        win[f"f{f}"] = (s0, s0 + T)
    for k in kinds:
        ev = smp.events.time_slice(*win[k])
        feats[k].append(inputs.represent(ev, smp, hspec).ravel())
    j_r = int(np.clip(np.searchsorted(starts, win["random"][0]), 0, len(starts) - 1))
    rc = np.corrcoef(con, nev)[0, 1] if con.std() > 0 and nev.std() > 0 else float("nan")
    rl = np.corrcoef(con, legib)[0, 1] if con.std() > 0 and legib.std() > 0 else float("nan")
    stats.append(dict(label=lab, rings=int(row[R.P_NRINGS]), spin_hz=row[R.P_OMEGA] / 2 / math.pi,
                      span_ms=(b - a) / 1e3, con_cv=float(con.std() / max(con.mean(), 1e-9)),
                      con_max_med=float(con.max() / max(np.median(con), 1)), r_con_nev=float(rc),
                      r_con_legib=float(rl), legib_cbw=float(legib[j_cbw]), legib_rand=float(legib[j_r]),
                      legib_mean=float(legib.mean()), legib_range=float(legib.max() - legib.min()),
                      allvis_frac=float((vis == int(row[R.P_NRINGS])).mean()),
                      allvis_cbw=bool(vis[j_cbw] == int(row[R.P_NRINGS])),
                      allvis_rand=bool(vis[j_r] == int(row[R.P_NRINGS])),
                      nev_cbw=int(nev[j_cbw]), nev_rand=int(nev[j_r]), nev_mean=float(nev.mean())))
print(f"features for {n} samples: {time.process_time() - t0:.0f} CPU s", flush=True)
json.dump(stats, open(path + ".stats.json", "w"))
np.savez_compressed(
    path + ".feats.npz", labels=ds.labels[idx], **{k: np.asarray(v, np.float32) for k, v in feats.items()}
)
