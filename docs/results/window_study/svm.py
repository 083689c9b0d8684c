"""Window study, step 2: the hats_svm recipe (standardised HATS, LinearSVC C = 1) per window kind on the same
seeded split, and per-class means of the stats.  Usage: python svm.py BALLS.h5 (after features.py)."""
import json
import sys

import numpy as np
from sklearn.svm import LinearSVC

from evsort.datasets.classify import split_dataset

base = sys.argv[1]
z = np.load(base + ".feats.npz")
y = z["labels"]
split = split_dataset(y, 0, 0.2, 0.1)
tr = np.concatenate([split.train, split.val])
te = split.test


def acc(xtr, ytr, xte, yte, C=1.0):
    m, s = xtr.mean(0), xtr.std(0)
    s[s == 0] = 1
    svm = LinearSVC(C=C, dual="auto", max_iter=5000, random_state=0).fit((xtr - m) / s, ytr)
    return float((svm.predict((xte - m) / s) == yte).mean())


def ci(p, n):
    return 1.96 * np.sqrt(p * (1 - p) / n)


res = {}
for k in z.files:
    if k == "labels":
        continue
    x = z[k].astype(np.float64)
    a = acc(x[tr], y[tr], x[te], y[te])
    res[k] = a
    print(f"{k:8s} {100 * a:5.1f} % ±{100 * ci(a, len(te)):.1f} (n_test={len(te)})")
# train on random, test on cbw and vice versa; and a C sweep for random/cbw
for k in ("cbw", "random"):
    for C in (0.01, 0.1):
        x = z[k].astype(np.float64)
        print(f"{k} C={C}: {100 * acc(x[tr], y[tr], x[te], y[te], C):.1f} %")
st = json.load(open(base + ".stats.json"))
if st:
    keys = [k for k in st[0] if k not in ("label",)]
    for lab in sorted({s["label"] for s in st}):
        ss = [s for s in st if s["label"] == lab]
        print(lab, " ".join(f"{k}={np.nanmean([float(s[k]) for s in ss]):.3g}" for k in keys))
