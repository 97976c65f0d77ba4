"""The world model's open-loop reward prediction of jobs, as a Markdown table.

usage: openloop_table.py [--from-step N] [--window W] NAME=JOB_DIR [NAME=JOB_DIR ...]

Reads each job's learner `metrics.jsonl` (e.g. hrl-data/jobs/job-1) and averages the
`openloop_*` records (agent/src/world_model.rs: the prior rolled forward under the batch's
actions from step 4 of each sequence) from learner update N on (default 0). With --window W,
one row per window of W updates instead of one row per job.

Columns: records averaged; `openloop_change_corr` (mean ± sd over the records: the
correlation of the predicted and the true change of the reward since the start step; a model
that only holds the last reward scores 0); `openloop_reward_corr`; `openloop_reward_mae`
against `persist_reward_mae` (predicting that the reward stays what it was) and their ratio
(below 1: better than holding the last reward).
"""

import json
import os
import statistics
import sys

KEYS = (
    "openloop_change_corr",
    "openloop_reward_corr",
    "openloop_reward_mae",
    "persist_reward_mae",
)


def records(job_dir, from_step=0):
    path = os.path.join(job_dir, "learner", "metrics.jsonl")
    out = []
    with open(path) as f:
        for line in f:
            if not line.strip():
                continue
            row = json.loads(line)
            if row.get("step", 0) >= from_step and all(k in row for k in KEYS):
                out.append(row)
    return out


def summary(rows):
    """Mean (and sd) of each key over `rows`; None when there are none."""
    if not rows:
        return None
    out = {"records": len(rows)}
    for key in KEYS:
        values = [r[key] for r in rows]
        out[key] = statistics.fmean(values)
        out[key + "_sd"] = statistics.stdev(values) if len(values) > 1 else 0.0
    persist = out["persist_reward_mae"]
    out["mae_ratio"] = out["openloop_reward_mae"] / persist if persist > 0 else float("nan")
    return out


def table(named, from_step=0, window=None):
    lines = [
        "| job | updates | records | change corr | reward corr | MAE | persist MAE | MAE / persist |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, job_dir in named:
        rows = records(job_dir, from_step)
        if not rows:
            lines.append(f"| {name} | - | 0 | | | | | |")
            continue
        groups = []
        if window:
            starts = sorted({(r["step"] - 1) // window * window for r in rows})
            for start in starts:
                groups.append(
                    (
                        f"{start}-{start + window}",
                        [r for r in rows if start < r["step"] <= start + window],
                    )
                )
        else:
            groups.append((f"{rows[0]['step']}-{rows[-1]['step']}", rows))
        for label, group in groups:
            s = summary(group)
            lines.append(
                f"| {name} | {label} | {s['records']} "
                f"| {s['openloop_change_corr']:.2f} ± {s['openloop_change_corr_sd']:.2f} "
                f"| {s['openloop_reward_corr']:.2f} | {s['openloop_reward_mae']:.2f} "
                f"| {s['persist_reward_mae']:.2f} | {s['mae_ratio']:.2f} |"
            )
    return "\n".join(lines)


def named_job(arg, form, doc):
    """`(name, job_dir)` of a `NAME=JOB_DIR` argument; exits naming what is wrong."""
    if "=" not in arg:
        sys.exit(f"expected {form}, got {arg!r}\n{doc}")
    name, job_dir = arg.split("=", 1)
    if not os.path.isfile(os.path.join(job_dir, "learner", "metrics.jsonl")):
        sys.exit(f"{name}: no learner/metrics.jsonl under {job_dir}")
    return name, job_dir


def main(argv):
    from_step, window, named = 0, None, []
    args = list(argv)
    while args:
        arg = args.pop(0)
        if arg in ("--from-step", "--window"):
            if not args:
                sys.exit(f"{arg} needs a number")
            value = int(args.pop(0))
            if value < 0 or (arg == "--window" and value == 0):
                sys.exit(f"{arg} must be {'positive' if arg == '--window' else '>= 0'}")
            if arg == "--from-step":
                from_step = value
            else:
                window = value
        else:
            named.append(named_job(arg, "NAME=JOB_DIR", __doc__))
    if not named:
        sys.exit(__doc__)
    print(table(named, from_step, window))


if __name__ == "__main__":
    main(sys.argv[1:])
