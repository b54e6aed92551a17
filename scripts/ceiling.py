#!/usr/bin/env python3
"""How much of the grasp networks' error hidden physics would remove (writes <csv stem>-fit.json, .md and .png).

Reads the CSV of `condex eval ceiling` (a row per trial: the label, each network's success
probability given the object's context draw, the hidden physics the grasp met) and fits
gradient-boosted trees on a network's score plus sets of columns, 5-fold cross-validated by
object (no object is in both the fit and the score; the same folds for every set). For each
set it reports the error rate (FP + FN) / (P + N) at threshold 0.5 on the target rows, its
difference from "+ context rate" with a standard error paired by object, and the
within-object ROC AUC. Every set after "refitted" includes the context's success rate, so
each difference is what that knowledge adds to what 10 context outcomes say of the object's
level.

The center of mass estimated from the context is also fitted out of fold: the likelihood
(success on the grasp's lever) and the prior's spread come from the other folds' objects.

    python3 -m venv /tmp/skvenv && /tmp/skvenv/bin/pip install numpy scikit-learn matplotlib
    /tmp/skvenv/bin/python scripts/ceiling.py docs/results/ceiling-letters-cc.csv --out docs/results
"""

import argparse
import csv
import json
import os
import sys
import textwrap

try:
    import numpy as np
    from sklearn.ensemble import HistGradientBoostingClassifier
    from sklearn.linear_model import LogisticRegression
    from sklearn.metrics import roc_auc_score
    from sklearn.model_selection import GroupKFold
except ImportError as e:
    sys.exit(f"ceiling.py needs numpy and scikit-learn ({e}): python3 -m venv /tmp/skvenv && /tmp/skvenv/bin/pip install numpy scikit-learn")

FOLDS = 5
PHYSICS_COM = ["mass_kg", "com_across_m", "com_along_m", "com_above_m"]
PHYSICS_CONTACT = ["friction_1", "friction_2", "density_1", "density_2", "contact_distance_1_m", "contact_distance_2_m"]
BASE = "+ context rate"


def load(path):
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        sys.exit(f"{path}: no rows")
    need = {"object", "context", "label", "context_rate", "center_x_m", "center_y_m", "axis_yaw_rad", "com_x_m", "com_y_m", "width_m"} | set(PHYSICS_COM) | set(PHYSICS_CONTACT)
    missing = need - set(rows[0])
    if missing:
        sys.exit(f"{path}: no column {sorted(missing)}: make it with `condex eval ceiling`")
    try:
        return {k: np.array([float(r[k]) if r[k] != "" else np.nan for r in rows]) for k in rows[0] if k != "category"}
    except ValueError as e:
        sys.exit(f"{path}: {e}")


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


def lever_design(d, axis, across):
    a, b = np.abs((d * across).sum(-1)), np.abs((d * axis).sum(-1))
    return np.stack([a, b, a * a, b * b], axis=-1)


def levers(cols, point_xy):
    """|lever| across and along each grasp's closing axis from its center to `point_xy`."""
    xy, axis, across = positions(cols)
    design = lever_design(point_xy - xy, axis, across)
    return {"lever_across": design[:, 0], "lever_along": design[:, 1]}


def mean_grasp_center(cols):
    xy, _, _ = positions(cols)
    obj = cols["object"].astype(int)
    out = np.zeros_like(xy)
    for o in np.unique(obj):
        out[obj == o] = xy[obj == o].mean(0)
    return out


def estimated_com(cols, fold_of, half_width_m=0.06, step_m=0.004):
    """Each object's center of mass as its context trials tell it: the posterior mean over a
    grid around the mean of the object's grasp centers (the visible shape's
    stand-in), under a logistic model of success on the grasp's |lever| to the center of mass
    and a Gaussian prior whose spread is the mean distance of the true center from the mean
    grasp center. Both are fitted on the other folds' objects (their context rows and true
    centers of mass: a likelihood better informed than any learner's)."""
    xy, axis, across = positions(cols)
    obj, ctx, y = cols["object"].astype(int), cols["context"] == 1, cols["label"].astype(int)
    true = np.stack([cols["com_x_m"], cols["com_y_m"]], axis=1)
    center = mean_grasp_center(cols)
    fold = np.array([fold_of[o] for o in obj])
    g = np.arange(-half_width_m, half_width_m + 1e-9, step_m)
    grid = np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2)
    out = np.zeros_like(xy)
    likelihoods = []
    for k in sorted(set(fold_of.values())):
        fit = ctx & (fold != k)
        # Unregularized: the levers are centimeters, and sklearn's default penalty (C = 1) would
        # shrink their slope about 3.5-fold.
        lik = LogisticRegression(C=1e6, max_iter=1000).fit(lever_design(true[fit] - xy[fit], axis[fit], across[fit]), y[fit])
        sigma = float(np.mean(np.linalg.norm(true[fold != k] - center[fold != k], axis=1)))
        likelihoods.append({"fold": k, "coef_across_across2_along_along2": lik.coef_[0].tolist(), "intercept": float(lik.intercept_[0]), "prior_sigma_m": sigma})
        for o in np.unique(obj[fold == k]):
            rows = np.where(obj == o)[0]
            c = rows[ctx[rows]]
            points = center[rows[0]] + grid
            z = lik.decision_function(lever_design(points[:, None, :] - xy[c][None], axis[c][None], across[c][None]).reshape(-1, 4)).reshape(len(grid), len(c))
            ll = (y[c] * -np.logaddexp(0, -z) + (1 - y[c]) * -np.logaddexp(0, z)).sum(1) - (grid**2).sum(1) / (2 * sigma**2)
            w = np.exp(ll - ll.max())
            out[rows] = (w[:, None] * points).sum(0) / w.sum()  # the posterior mean
    targets = ~ctx
    errors = {
        "estimated_from_context": float(np.mean(np.linalg.norm(out - true, axis=1)[targets])),
        "mean_grasp_center": float(np.mean(np.linalg.norm(center - true, axis=1)[targets])),
    }
    return out, errors, likelihoods


def within_object_auc(score, y, groups):
    """Mean over objects (with both outcomes among the rows) of the ROC AUC of `score` among
    the object's own trials: how well it ranks one object's grasps, which is all a policy
    choosing among one scene's candidates uses. A shift of every score of an object (how hard
    the object is) leaves it unchanged."""
    aucs = [roc_auc_score(y[groups == o], score[groups == o]) for o in np.unique(groups) if 0 < y[groups == o].sum() < (groups == o).sum()]
    return float(np.mean(aucs)) if aucs else float("nan")


def cross_validated(cols, names, rows, fold_of, seed=0):
    """Out-of-fold probabilities of the rows `rows` from trees on the columns `names`."""
    x, y = features(cols, names)[rows], cols["label"].astype(int)[rows]
    fold = np.array([fold_of[o] for o in cols["object"].astype(int)[rows]])
    oof = np.zeros(len(y))
    for k in sorted(set(fold_of.values())):
        clf = HistGradientBoostingClassifier(max_iter=300, learning_rate=0.05, random_state=seed)
        clf.fit(x[fold != k], y[fold != k])
        oof[fold == k] = clf.predict_proba(x[fold == k])[:, 1]
    return oof


def per_object_error(wrong, groups):
    objects = np.unique(groups)
    return np.array([wrong[groups == o].mean() for o in objects])


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("csv")
    ap.add_argument("--out", default=None, help="directory for <csv stem>-fit.json and .md")
    a = ap.parse_args()
    cols = load(a.csv)
    targets = cols["context"] == 0
    if not (cols["context"] == 1).any():
        sys.exit(f"{a.csv}: no context rows: make it with `condex eval ceiling --context K`, K at least 1")
    groups = cols["object"].astype(int)[targets]
    y = cols["label"].astype(int)[targets]
    if len(np.unique(groups)) < FOLDS:
        sys.exit(f"{a.csv}: {len(np.unique(groups))} objects; the {FOLDS}-fold fits need at least {FOLDS}")
    fold_of = {}
    for k, (_, score) in enumerate(GroupKFold(n_splits=FOLDS).split(groups, y, groups)):
        for o in np.unique(groups[score]):
            fold_of[int(o)] = k
    est, com_errors, likelihoods = estimated_com(cols, fold_of)
    for k, v in levers(cols, est).items():
        cols[f"estimated_{k}"] = v
    for k, v in levers(cols, np.stack([cols["com_x_m"], cols["com_y_m"]], axis=1)).items():
        cols[f"true_{k}"] = v
    nets = [k for k in cols if k.startswith("p_")]
    report = {
        "csv": a.csv,
        "rows": int(targets.sum()),
        "objects": int(len(np.unique(groups))),
        "positive_rate": float(y.mean()),
        "folds": FOLDS,
        "center_of_mass_error_m": com_errors,
        "center_of_mass_likelihood_per_fold": likelihoods,
        "error": {},
        "paired_vs_context_rate": {},
        "within_object_auc": {},
    }
    print(f"center of mass, mean error: estimated from the context {com_errors['estimated_from_context'] * 100:.2f} cm, the mean grasp center {com_errors['mean_grasp_center'] * 100:.2f} cm")
    rate = ["context_rate"]
    for net in nets:
        sets = {
            "refitted": [net],
            BASE: [net] + rate,
            "+ lever to the estimated center of mass": [net] + rate + ["estimated_lever_across", "estimated_lever_along"],
            "+ lever to the true center of mass": [net] + rate + ["true_lever_across", "true_lever_along"],
            "+ true mass and lever": [net] + rate + ["mass_kg", "true_lever_across", "true_lever_along"],
            "+ parts under the fingers": [net] + rate + ["width_m"] + PHYSICS_CONTACT,
            "+ every hidden column": [net] + rate + ["width_m"] + PHYSICS_COM + PHYSICS_CONTACT,
        }
        raw = cols[net][targets]
        errors = {"at 0.5": float(np.mean((raw >= 0.5) != y))}
        aucs = {"at 0.5": within_object_auc(raw, y, groups)}
        wrong = {}
        for name, names in sets.items():
            oof = cross_validated(cols, names, targets, fold_of)
            wrong[name] = ((oof >= 0.5) != y).astype(float)
            errors[name] = float(wrong[name].mean())
            aucs[name] = within_object_auc(oof, y, groups)
        base = per_object_error(wrong[BASE], groups)
        paired = {}
        for name in sets:
            d = per_object_error(wrong[name], groups) - base
            paired[name] = {"difference": float(d.mean()), "standard_error": float(d.std(ddof=1) / np.sqrt(len(d)))}
        for name in errors:
            p = paired.get(name)
            print(f"{net} {name}: error {errors[name]:.3f}" + (f" ({p['difference']:+.3f} +- {p['standard_error']:.3f})" if p else "") + f", within-object AUC {aucs[name]:.3f}", flush=True)
        report["error"][net[2:]] = errors
        report["paired_vs_context_rate"][net[2:]] = paired
        report["within_object_auc"][net[2:]] = aucs
    physics = ["width_m"] + PHYSICS_COM + PHYSICS_CONTACT
    oof = cross_validated(cols, physics, targets, fold_of)
    report["hidden physics alone"] = {"error": float(np.mean((oof >= 0.5) != y)), "within_object_auc": within_object_auc(oof, y, groups)}
    print(f"hidden physics alone: {report['hidden physics alone']}")
    if a.out:
        write(a, report)


def write(a, report):
    stem = os.path.splitext(os.path.basename(a.csv))[0] + "-fit"
    os.makedirs(a.out, exist_ok=True)
    with open(os.path.join(a.out, f"{stem}.json"), "w") as f:
        json.dump(report, f, indent=2)
    names = list(next(iter(report["error"].values())))
    head = ["| network | " + " | ".join(names) + " |", "| --- |" + " --- |" * len(names)]
    lines = [
        f"Error rate, {report['folds']}-fold cross-validated by object, {report['rows']} target trials of {report['objects']} objects "
        f"(`scripts/ceiling.py {a.csv}`); in brackets the difference from \"{BASE}\", paired by object, with its standard error. "
        "Every set after \"refitted\" includes the context's success rate.",
        "",
    ] + head
    for net, errors in report["error"].items():
        paired = report["paired_vs_context_rate"][net]
        cells = [f"{v:.3f}" + (f" ({paired[n]['difference']:+.3f} ± {paired[n]['standard_error']:.3f})" if n in paired and n != BASE else "") for n, v in errors.items()]
        lines.append(f"| {net} | " + " | ".join(cells) + " |")
    lines += ["", "Within-object ROC AUC (the mean over objects of how well the score ranks the object's own trials):", ""] + head
    for net, aucs in report["within_object_auc"].items():
        lines.append(f"| {net} | " + " | ".join(f"{v:.3f}" for v in aucs.values()) + " |")
    ce, alone = report["center_of_mass_error_m"], report["hidden physics alone"]
    coef = [l["coef_across_across2_along_along2"][0] for l in report["center_of_mass_likelihood_per_fold"]]
    lines += [
        "",
        f"The hidden columns alone (no network, no context): {alone['error']:.3f}, within-object AUC {alone['within_object_auc']:.3f}. "
        f"The center of mass estimated from the context is off by {ce['estimated_from_context'] * 100:.2f} cm on average, the mean of the object's grasp centers by {ce['mean_grasp_center'] * 100:.2f} cm; "
        f"the likelihood's log-odds slope on the lever across the axis is {min(coef):.1f} to {max(coef):.1f} per meter over the folds.",
        "",
    ]
    rerun = os.path.splitext(a.csv)[0] + ".json"  # `condex eval ceiling`'s summary
    if os.path.exists(rerun):
        with open(rerun) as f:
            summary = json.load(f)
        r = summary["rerun"]
        lines.append(f"Re-run in the physics trial: {r['reproduced']} of {r['trials']} trials reproduced their recorded outcome.")
        for m in summary["moved_grasps"]:
            lines.append(f"Grasp center moved {m['moved_m'] * 1000:.3f} mm: {m['changed']} of {m['trials']} trials changed outcome ({m['changed'] / m['trials']:.3f}).")
        lines.append("")
    with open(os.path.join(a.out, f"{stem}.md"), "w") as f:
        f.write("\n".join(lines))
    print(f"wrote {os.path.join(a.out, stem)}.json and .md")
    plot(report, os.path.join(a.out, f"{stem}.png"), os.path.basename(a.csv))


def plot(report, path, title):
    """Error and within-object AUC per network and column set, as grouped bars."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print(f"no plot: matplotlib is not installed (pip install matplotlib) for {path}")
        return
    nets = list(report["error"])
    names = list(report["error"][nets[0]])
    fig, axes = plt.subplots(2, 1, figsize=(12, 8), sharex=True)
    width = 0.8 / len(nets)
    for ax, key, label in [(axes[0], "error", "error rate at 0.5"), (axes[1], "within_object_auc", "within-object ROC AUC")]:
        for i, net in enumerate(nets):
            values = [report[key][net][n] for n in names]
            ax.bar(np.arange(len(names)) + (i - (len(nets) - 1) / 2) * width, values, width, label=net)
        ax.set_ylabel(label)
        lo = min(min(report[key][n].values()) for n in nets)
        hi = max(max(report[key][n].values()) for n in nets)
        ax.set_ylim(lo - 0.03, hi + 0.02)
        ax.grid(axis="y", alpha=0.3)
    axes[0].legend(fontsize=8, ncol=len(nets))
    axes[0].set_title(f"what hidden knowledge would be worth to each network ({title}, {report['rows']} target trials)")
    axes[1].set_xticks(np.arange(len(names)))
    axes[1].set_xticklabels([textwrap.fill(n, 16) for n in names], fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
