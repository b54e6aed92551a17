#!/usr/bin/env python3
"""How much of the grasp networks' error hidden physics would remove (writes <csv stem>-fit.json and .md).

Reads the CSV of `condex eval ceiling` (one row per target trial: the label, each network's
success probability with the row's object's context draw, the hidden physics the grasp met)
and fits gradient-boosted trees on sets of columns, 5-fold cross-validated by object (no
object is in both the fit and the score), reporting each set's error rate (FP + FN) / (P + N)
at threshold 0.5. The network columns alone, refitted, are the reference: the difference a
set of hidden columns makes over them is what that knowledge is worth to that network.

    python3 -m venv /tmp/skvenv && /tmp/skvenv/bin/pip install numpy scikit-learn
    /tmp/skvenv/bin/python scripts/ceiling.py docs/results/ceiling-letters-cc.csv --out docs/results
"""

import argparse
import csv
import json
import os
import sys

try:
    import numpy as np
    from sklearn.ensemble import HistGradientBoostingClassifier
    from sklearn.model_selection import GroupKFold
except ImportError as e:
    sys.exit(f"ceiling.py needs numpy and scikit-learn ({e}): python3 -m venv /tmp/skvenv && /tmp/skvenv/bin/pip install numpy scikit-learn")

PHYSICS_COM = ["mass_kg", "com_across_m", "com_along_m", "com_above_m"]
PHYSICS_CONTACT = ["friction_1", "friction_2", "density_1", "density_2", "contact_distance_1_m", "contact_distance_2_m"]


def load(path):
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        sys.exit(f"{path}: no rows")
    cols = {k: np.array([float(r[k]) if r[k] != "" else np.nan for r in rows]) for k in rows[0] if k != "category"}
    return cols


def logit(p):
    p = np.clip(p, 1e-5, 1 - 1e-5)
    return np.log(p / (1 - p))


def features(cols, names):
    out = []
    for n in names:
        v = cols[n]
        out.append(logit(v) if n.startswith("p_") else v)
        if n == "friction_2":  # the finger that slips first
            out.append(np.minimum(cols["friction_1"], cols["friction_2"]))
        if n == "com_across_m":
            out.append(np.abs(v))
    return np.stack(out, axis=1)


def positions(cols):
    xy = np.stack([cols["center_x_m"], cols["center_y_m"]], axis=1)
    axis = np.stack([np.cos(cols["axis_yaw_rad"]), np.sin(cols["axis_yaw_rad"])], axis=1)
    across = np.stack([-axis[:, 1], axis[:, 0]], axis=1)
    return xy, axis, across


def levers(cols, point_xy):
    """|lever| across and along each grasp's closing axis from its center to `point_xy`."""
    xy, axis, across = positions(cols)
    d = point_xy - xy
    return {"lever_across": np.abs((d * across).sum(1)), "lever_along": np.abs((d * axis).sum(1))}


def estimated_com(cols, prior_sigma_m=0.023, half_width_m=0.06, step_m=0.004):
    """Each object's center of mass as its context trials tell it: the maximum a posteriori
    point of a grid around the mean of the object's grasp centers (the visible shape's
    stand-in), under a logistic model of success on the grasp's |lever| to the center of mass
    (fitted on the context rows, with the true center of mass: a likelihood better informed
    than any learner's) and a Gaussian prior of the centers' spread (2.3 cm: the measured mean
    distance of the true center from the mean grasp center)."""
    from sklearn.linear_model import LogisticRegression

    xy, axis, across = positions(cols)
    obj, ctx, y = cols["object"].astype(int), cols["context"] == 1, cols["label"].astype(int)
    true = np.stack([cols["com_x_m"], cols["com_y_m"]], axis=1)

    def design(d, ax, ac):
        a, b = np.abs((d * ac).sum(-1)), np.abs((d * ax).sum(-1))
        return np.stack([a, b, a * a, b * b], axis=-1)

    lik = LogisticRegression().fit(design(true[ctx] - xy[ctx], axis[ctx], across[ctx]), y[ctx])
    g = np.arange(-half_width_m, half_width_m + 1e-9, step_m)
    grid = np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2)
    out = np.zeros_like(xy)
    for o in np.unique(obj):
        rows = np.where(obj == o)[0]
        c = rows[ctx[rows]]
        points = xy[rows].mean(0) + grid
        z = lik.decision_function(design(points[:, None, :] - xy[c][None], axis[c][None], across[c][None]).reshape(-1, 4)).reshape(len(grid), len(c))
        ll = (y[c] * -np.logaddexp(0, -z) + (1 - y[c]) * -np.logaddexp(0, z)).sum(1) - (grid**2).sum(1) / (2 * prior_sigma_m**2)
        out[rows] = points[np.argmax(ll)]
    return out, float(np.mean(np.linalg.norm(out - true, axis=1)[~ctx])), float(np.mean(np.linalg.norm(xy_mean(cols) - true, axis=1)[~ctx]))


def xy_mean(cols):
    xy, _, _ = positions(cols)
    obj = cols["object"].astype(int)
    out = np.zeros_like(xy)
    for o in np.unique(obj):
        out[obj == o] = xy[obj == o].mean(0)
    return out


def cv_error(cols, names, rows, folds=5, seed=0):
    x, y, groups = features(cols, names)[rows], cols["label"].astype(int)[rows], cols["object"].astype(int)[rows]
    oof = np.zeros(len(y))
    for fit, score in GroupKFold(n_splits=folds).split(x, y, groups):
        clf = HistGradientBoostingClassifier(max_iter=300, learning_rate=0.05, random_state=seed)
        clf.fit(x[fit], y[fit])
        oof[score] = clf.predict_proba(x[score])[:, 1]
    return float(np.mean((oof >= 0.5) != y)), within_object_auc(oof, y, groups)


def within_object_auc(score, y, groups):
    """Mean over objects (with both outcomes among the rows) of the ROC AUC of `score` among
    the object's own trials: how well it ranks one object's grasps, which is all a policy
    choosing among one scene's candidates uses. A shift of every score of an object (how hard
    the object is) leaves it unchanged."""
    from sklearn.metrics import roc_auc_score

    aucs = [roc_auc_score(y[groups == o], score[groups == o]) for o in np.unique(groups) if 0 < y[groups == o].sum() < (groups == o).sum()]
    return float(np.mean(aucs))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("csv")
    ap.add_argument("--out", default=None, help="directory for ceiling-<name>.json and .md")
    a = ap.parse_args()
    cols = load(a.csv)
    targets = cols["context"] == 0
    est, est_error_m, mean_error_m = estimated_com(cols)
    for k, v in levers(cols, est).items():
        cols[f"estimated_{k}"] = v
    for k, v in levers(cols, np.stack([cols["com_x_m"], cols["com_y_m"]], axis=1)).items():
        cols[f"true_{k}"] = v
    nets = [k for k in cols if k.startswith("p_")]
    y = cols["label"][targets]
    report = {
        "csv": a.csv,
        "rows": int(targets.sum()),
        "objects": int(len(set(cols["object"]))),
        "positive_rate": float(y.mean()),
        "center_of_mass_error_m": {"estimated_from_context": est_error_m, "mean_grasp_center": mean_error_m},
        "networks": {},
    }
    print(f"center of mass, mean error: estimated from the context {est_error_m * 100:.2f} cm, the mean grasp center {mean_error_m * 100:.2f} cm")
    for net in nets:
        raw = float(np.mean((cols[net][targets] >= 0.5) != y))
        raw_auc = within_object_auc(cols[net][targets], y, cols["object"][targets].astype(int))
        sets = {
            "refitted": [net],
            "+ context rate": [net, "context_rate"],
            "+ lever to the estimated center of mass": [net, "context_rate", "estimated_lever_across", "estimated_lever_along"],
            "+ lever to the true center of mass": [net, "true_lever_across", "true_lever_along"],
            "+ true mass and lever": [net, "mass_kg", "true_lever_across", "true_lever_along"],
            "+ parts under the fingers": [net, "width_m"] + PHYSICS_CONTACT,
            "+ every hidden column": [net, "width_m", "object_rate_others"] + PHYSICS_COM + PHYSICS_CONTACT,
        }
        errors, aucs = {"at 0.5": raw}, {"at 0.5": raw_auc}
        for name, names in sets.items():
            errors[name], aucs[name] = cv_error(cols, names, targets)
            print(f"{net} {name}: error {errors[name]:.3f}, within-object AUC {aucs[name]:.3f}", flush=True)
        report["networks"][net[2:]] = errors
        report.setdefault("within_object_auc", {})[net[2:]] = aucs
    report["hidden physics alone"], report["hidden physics alone, within-object AUC"] = cv_error(cols, ["width_m", "object_rate_others"] + PHYSICS_COM + PHYSICS_CONTACT, targets)
    print(f"hidden physics alone: {report['hidden physics alone']:.3f}")
    if a.out:
        stem = os.path.splitext(os.path.basename(a.csv))[0] + "-fit"
        os.makedirs(a.out, exist_ok=True)
        with open(os.path.join(a.out, f"{stem}.json"), "w") as f:
            json.dump(report, f, indent=2)
        first = next(iter(report["networks"].values()))
        lines = [
            f"Error rate, 5-fold cross-validated by object, {report['rows']} target trials of {report['objects']} objects (`scripts/ceiling.py {a.csv}`):",
            "",
            "| network | " + " | ".join(first) + " |",
            "| --- |" + " --- |" * len(first),
        ]
        for net, errors in report["networks"].items():
            lines.append(f"| {net} | " + " | ".join(f"{v:.3f}" for v in errors.values()) + " |")
        lines += ["", "Within-object ROC AUC (the mean over objects of how well the score ranks the object's own trials):", "", "| network | " + " | ".join(first) + " |", "| --- |" + " --- |" * len(first)]
        for net, aucs in report["within_object_auc"].items():
            lines.append(f"| {net} | " + " | ".join(f"{v:.3f}" for v in aucs.values()) + " |")
        ce = report["center_of_mass_error_m"]
        lines += [
            "",
            f"The hidden columns alone (no network): {report['hidden physics alone']:.3f} (within-object AUC {report['hidden physics alone, within-object AUC']:.3f}). The center of mass estimated from the context is off by {ce['estimated_from_context'] * 100:.2f} cm on average; the mean of the object's grasp centers by {ce['mean_grasp_center'] * 100:.2f} cm.",
            "",
        ]
        rerun = os.path.splitext(a.csv)[0] + ".json"  # `condex eval ceiling`'s summary
        if os.path.exists(rerun):
            with open(rerun) as f:
                summary = json.load(f)
            r = summary["rerun"]
            lines.append(f"Re-run in the physics trial: {r['reproduced']} of {r['trials']} trials reproduced their recorded outcome.")
            for m in summary["moved_grasps"]:
                lines.append(f"Grasp center moved {m['moved_m'] * 1000:.1f} mm: {m['changed']} of {m['trials']} trials changed outcome ({m['changed'] / m['trials']:.3f}).")
            lines.append("")
        with open(os.path.join(a.out, f"{stem}.md"), "w") as f:
            f.write("\n".join(lines))
        print(f"wrote {os.path.join(a.out, stem)}.json and .md")


if __name__ == "__main__":
    main()
