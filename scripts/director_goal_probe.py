"""Which part of Director fails on a navigation task: the goal space, the manager or the worker.

Reads `hrl-eval` runs made with `diagnostics = "..."` (Director only; `actor/src/eval.rs`):
each run's `evaluation.jsonl` (the episodes' top-down paths and targets) and its
`diagnostics.jsonl` (per agent step: the reward head's prediction for the state and for the
worker's goal, and, at every step, for the goals the manager could pick: codes drawn
uniformly, codes drawn from the manager, its mode). Prints one Markdown table (one row per
run) and, with `--plot`, draws each run's first episode over time.

What each column asks:
- `probe r`: the correlation over agent steps of the reward head's prediction for the state
  with the true training reward of the step (recomputed from the path and the targets: the
  `*_box5_touch` reward, minus the distance plus 50 per touch, summed over the action
  repeat's env steps); `probe r, no touch` leaves out the steps that touched a target, so it
  asks whether the head reads the distance. Near 1: the reward head can score goals.
  `reward now` and `true reward` are the two means.
- `goal - now`: predicted reward of the manager's goal minus that of the state it was picked
  in, at decisions. Above 0: the manager asks for better states.
- `uniform max - goal`: how much better the best of the uniform codes would be. Large: the
  goal space holds rewarding goals the manager does not pick.
- `manager - uniform`: mean predicted reward of the manager's samples minus that of uniform
  codes. Near 0: the manager has no preference for rewarding goals.
- `logp r`: correlation over uniform codes of the manager's log-probability with their
  predicted reward (mean over decisions).
- `--latent-probe` (runs written with `diagnostic_features = true`): a ridge regression from
  the latent (`deter` then `stoch`) to the true reward and to the distance, held out by
  episode (two folds), on the steps that touched no target, beside the reward head's own
  r^2 there. Latent R^2 well above the head's: the world model holds the distance and the
  head does not read it; both low: the latent does not hold it (linearly).
- `approach`: the true distance to the target after the goal's horizon minus at the
  decision (metres; negative: the agent got closer), and `cos end`: the worker's reward
  (cosine_max of goal and state) at the step before the next decision.

`python3 scripts/director_goal_probe.py [--plot FILE] NAME=RUN_DIR ...`, where each RUN_DIR
holds `evaluation.jsonl` and `diagnostics.jsonl` (the action repeat is read off each
episode's path length over its agent steps). A flat agent's run has only `reward_now`, so
only its `probe r` and `reward now` columns are filled: the world model's half of the
question, for comparison. Run it with the project's venv (`.venv/bin/python`) for
`--plot` (Pillow).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

TARGET_EPSILON = 0.9  # hrl_envs.specs.TARGET_EPSILON: a touch re-spawns the target
TOUCH_BONUS = 50.0  # hrl_envs.specs.NAV_TOUCH_BONUS: the box5_touch training reward's


def target_per_step(path, targets):
    """The index of the target in view at each path point (a touch re-spawns it), and
    whether the env step that arrived there touched the target."""
    k, out, touched = 0, [0], [False]
    for x, y in path[1:]:
        tx, ty = targets[k]
        touch = math.hypot(x - tx, y - ty) < TARGET_EPSILON
        if touch and k + 1 < len(targets):
            k += 1
        out.append(k)
        touched.append(touch)
    return out, touched


def training_rewards(path, targets, ks, touched):
    """The `*_box5_touch` training reward of each env step (hrl_envs.navtask: minus the
    distance to the target it moved toward, plus TOUCH_BONUS on a touch); index 0 (the
    reset) has none."""
    out = [0.0]
    for i in range(1, len(path)):
        tx, ty = targets[ks[i - 1]]
        dist = math.hypot(path[i][0] - tx, path[i][1] - ty)
        out.append(-dist + (TOUCH_BONUS if touched[i] else 0.0))
    return out


def load_run(run_dir: Path):
    episodes = {}
    for line in (run_dir / "evaluation.jsonl").read_text().splitlines():
        row = json.loads(line)
        td = row.get("top_down")
        if td is None:
            raise SystemExit(f"{run_dir}: evaluation rows have no top_down (not a navigation task)")
        path = td["path"]
        targets = td["targets"]
        ks, touched = target_per_step(path, targets)
        # The path has one point per env step; diagnostics one row per agent step, whose
        # reward is the sum over its env steps (what the reward head learnt to predict).
        repeat = max(1, round((len(path) - 1) / max(1.0, row["metrics"]["length"])))
        env_rewards = training_rewards(path, targets, ks, touched)
        dist = [math.hypot(p[0] - targets[k][0], p[1] - targets[k][1]) for p, k in zip(path, ks)]
        steps = (len(path) - 1) // repeat
        reward = [0.0] + [sum(env_rewards[(s - 1) * repeat + 1: s * repeat + 1])
                          for s in range(1, steps + 1)]
        touch = [False] + [any(touched[(s - 1) * repeat + 1: s * repeat + 1])
                           for s in range(1, steps + 1)]
        dist = dist[::repeat][: steps + 1]
        if row["episode"] in episodes:
            raise SystemExit(f"{run_dir}: episode {row['episode']} twice (a suite of several "
                             "entries; this script reads one-entry navigation suites)")
        episodes[row["episode"]] = (dist, reward, touch)
    by_episode = {}
    for line in (run_dir / "diagnostics.jsonl").read_text().splitlines():
        row = json.loads(line)
        values = dict(row["values"])
        if "feat" in row:
            values["feat"] = row["feat"]
        by_episode.setdefault(row["episode"], {})[row["step"]] = values
    if not by_episode:
        raise SystemExit(f"{run_dir}: diagnostics.jsonl is empty (a flat agent has none)")
    out = []
    for episode, (dist, reward, touch) in sorted(episodes.items()):
        out.append({"episode": episode, "dist": dist, "reward": reward, "touch": touch,
                    "steps": by_episode.get(episode, {})})
    return out


def mean(xs):
    xs = list(xs)
    return sum(xs) / len(xs) if xs else float("nan")


def corr(xs, ys):
    mx, my = mean(xs), mean(ys)
    sxy = sum((x - mx) * (y - my) for x, y in zip(xs, ys))
    sxx = sum((x - mx) ** 2 for x in xs)
    syy = sum((y - my) ** 2 for y in ys)
    return sxy / math.sqrt(sxx * syy) if sxx > 0 and syy > 0 else float("nan")


def summarise(episodes):
    now, truth, now_far, truth_far = [], [], [], []
    gain, room, pref, logp, entropy, approach, cos_end = [], [], [], [], [], [], []
    decisions, touches = 0, 0
    for ep in episodes:
        steps, dist = ep["steps"], ep["dist"]
        order = sorted(steps)
        for t in order:
            v = steps[t]
            if 1 <= t < len(ep["reward"]):
                now.append(v["reward_now"])
                truth.append(ep["reward"][t])
                touches += ep["touch"][t]
                if not ep["touch"][t]:
                    now_far.append(v["reward_now"])
                    truth_far.append(ep["reward"][t])
        decided = [t for t in order if steps[t].get("decided", 0.0) > 0.5]
        for i, t in enumerate(decided):
            v = steps[t]
            decisions += 1
            gain.append(v["reward_goal"] - v["reward_now"])
            room.append(v["uniform_reward_max"] - v["reward_goal"])
            pref.append(v["manager_reward_mean"] - v["uniform_reward_mean"])
            logp.append(v["logp_reward_corr"])
            entropy.append(v["manager_entropy"])
            if i + 1 < len(decided):
                nxt = decided[i + 1]
                if nxt < len(dist):
                    approach.append(dist[nxt] - dist[t])
                if nxt - 1 in steps:
                    cos_end.append(steps[nxt - 1]["cosine_goal"])
    return {
        "episodes": len(episodes),
        "decisions": decisions,
        "touches": touches,
        "probe r": corr(now, truth),
        "probe r, no touch": corr(now_far, truth_far),
        "reward now": mean(now),
        "true reward": mean(truth),
        "goal - now": mean(gain),
        "uniform max - goal": mean(room),
        "manager - uniform": mean(pref),
        "logp r": mean(logp),
        "entropy": mean(entropy),
        "approach (m)": mean(approach),
        "cos end": mean(cos_end),
    }


def ridge_r2(x_train, y_train, x_test, y_test, alpha=1.0):
    """Held-out R^2 of a ridge regression (features standardised on the training part)."""
    import numpy as np

    mu, sd = x_train.mean(0), x_train.std(0) + 1e-6
    a, b = (x_train - mu) / sd, (x_test - mu) / sd
    ym = y_train.mean()
    w = np.linalg.solve(a.T @ a + alpha * np.eye(a.shape[1]), a.T @ (y_train - ym))
    pred = b @ w + ym
    return 1.0 - ((y_test - pred) ** 2).sum() / ((y_test - y_test.mean()) ** 2).sum()


def latent_probe(episodes):
    """What the world model's latent holds, by a linear probe: held-out R^2 (two folds, by
    episode) of the true reward and of the distance to the target in view, from the
    diagnostics' `feat` at the steps that touched no target; beside it the reward head's
    own r^2 on the same steps (its squared correlation: the best a linear recalibration of
    the head would do)."""
    import numpy as np

    rows = {0: ([], [], [], []), 1: ([], [], [], [])}  # fold -> feat, reward, dist, head
    for i, ep in enumerate(episodes):
        feat, reward, dist, head = rows[i % 2]
        for t, v in ep["steps"].items():
            if 1 <= t < len(ep["reward"]) and not ep["touch"][t]:
                if "feat" not in v:
                    raise SystemExit("--latent-probe needs diagnostics written with "
                                     "diagnostic_features = true")
                feat.append(v["feat"])
                reward.append(ep["reward"][t])
                dist.append(ep["dist"][t])
                head.append(v["reward_now"])
    if not rows[0][0] or not rows[1][0]:
        return {"latent R2 reward": float("nan"), "latent R2 dist": float("nan"),
                "head r2": float("nan")}
    arr = {f: [np.asarray(c, dtype=np.float64) for c in rows[f]] for f in rows}
    r2_reward = np.mean([ridge_r2(arr[f][0], arr[f][1], arr[1 - f][0], arr[1 - f][1])
                         for f in (0, 1)])
    r2_dist = np.mean([ridge_r2(arr[f][0], arr[f][2], arr[1 - f][0], arr[1 - f][2])
                       for f in (0, 1)])
    head = np.concatenate([arr[0][3], arr[1][3]])
    truth = np.concatenate([arr[0][1], arr[1][1]])
    return {"latent R2 reward": float(r2_reward), "latent R2 dist": float(r2_dist),
            "head r2": corr(head.tolist(), truth.tolist()) ** 2}


def plot(runs, path: Path):
    """Each run's first episode over time, one panel per run (Pillow: the venv has no
    matplotlib)."""
    from PIL import Image, ImageDraw

    width, panel, left, right, top, bottom = 1100, 260, 60, 20, 28, 30
    series = [  # (label, colour, kind)
        ("true training reward of the step", (0, 0, 0), "line"),
        ("predicted reward of the state", (31, 119, 180), "line"),
        ("predicted reward of the manager's goal", (214, 39, 40), "line"),
        ("best of the uniform codes (at decisions)", (44, 160, 44), "dot"),
        ("mean of the manager's samples (at decisions)", (255, 127, 14), "dot"),
    ]
    legend = 18 * len(series) + 10
    image = Image.new("RGB", (width, legend + panel * len(runs)), "white")
    draw = ImageDraw.Draw(image)
    for k, (label, colour, _) in enumerate(series):
        y = 6 + 18 * k
        draw.rectangle([left, y + 4, left + 24, y + 8], fill=colour)
        draw.text((left + 32, y), label, fill=(0, 0, 0))
    for r, (name, episodes) in enumerate(runs):
        ep = episodes[0]
        steps = ep["steps"]
        ts = sorted(t for t in steps if 1 <= t < len(ep["reward"]))
        lines = [
            [ep["reward"][t] for t in ts],
            [steps[t]["reward_now"] for t in ts],
            [steps[t].get("reward_goal") for t in ts],
        ]
        dec = [t for t in ts if steps[t].get("decided", 0.0) > 0.5]
        dots = [
            [(t, steps[t]["uniform_reward_max"]) for t in dec],
            [(t, steps[t]["manager_reward_mean"]) for t in dec],
        ]
        values = [v for line in lines for v in line if v is not None]
        values += [v for d in dots for _, v in d]
        lo, hi = min(values), max(values)
        hi = hi if hi > lo else lo + 1.0
        y0 = legend + r * panel
        x_of = lambda t: left + (width - left - right) * t / max(1, ts[-1])
        y_of = lambda v: y0 + top + (panel - top - bottom) * (hi - v) / (hi - lo)
        draw.rectangle([left, y0 + top, width - right, y0 + panel - bottom], outline=(160, 160, 160))
        draw.text((left, y0 + 8), f"{name}: episode {ep['episode']}", fill=(0, 0, 0))
        for v in (lo, (lo + hi) / 2, hi):
            draw.text((4, y_of(v) - 6), f"{v:.1f}", fill=(0, 0, 0))
            draw.line([left, y_of(v), width - right, y_of(v)], fill=(225, 225, 225))
        for t in range(0, ts[-1] + 1, 100):
            draw.text((x_of(t) - 8, y0 + panel - bottom + 4), str(t), fill=(0, 0, 0))
        for line, (_, colour, _) in zip(lines, series):
            pts = [(x_of(t), y_of(v)) for t, v in zip(ts, line) if v is not None]
            if len(pts) > 1:
                draw.line(pts, fill=colour, width=2 if colour == (0, 0, 0) else 1)
        for d, (_, colour, _) in zip(dots, series[3:]):
            for t, v in d:
                draw.ellipse([x_of(t) - 2, y_of(v) - 2, x_of(t) + 2, y_of(v) + 2], fill=colour)
    draw.text((width // 2 - 30, image.height - 14), "agent step", fill=(0, 0, 0))
    image.save(path)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", help="NAME=RUN_DIR")
    ap.add_argument("--plot", type=Path, help="draw each run's first episode to this PNG")
    ap.add_argument("--latent-probe", action="store_true",
                    help="also probe the latent (needs diagnostic_features = true; numpy)")
    args = ap.parse_args(argv)
    runs = []
    for spec in args.runs:
        name, sep, d = spec.partition("=")
        if not sep:
            ap.error(f"{spec!r}: expected NAME=RUN_DIR")
        runs.append((name, load_run(Path(d))))
    cols = ["episodes", "touches", "decisions", "probe r", "probe r, no touch", "reward now",
            "true reward", "goal - now", "uniform max - goal",
            "manager - uniform", "logp r", "entropy", "approach (m)", "cos end"]
    print("| run | " + " | ".join(cols) + " |")
    print("|---|" + "---|" * len(cols))
    for name, episodes in runs:
        s = summarise(episodes)
        cells = [str(s[c]) if isinstance(s[c], int) else f"{s[c]:.2f}" for c in cols]
        print(f"| {name} | " + " | ".join(cells) + " |")
    if args.latent_probe:
        print()
        print("| run | head r2 (no touch) | latent R2, reward (no touch) | latent R2, distance |")
        print("|---|---|---|---|")
        for name, episodes in runs:
            p = latent_probe(episodes)
            print(f"| {name} | {p['head r2']:.2f} | {p['latent R2 reward']:.2f} | "
                  f"{p['latent R2 dist']:.2f} |")
    if args.plot:
        plot(runs, args.plot)
        print(f"wrote {args.plot}", file=sys.stderr)


if __name__ == "__main__":
    main()
