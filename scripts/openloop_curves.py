"""The world model's open-loop reward prediction over training, several seeds per group.

usage: openloop_curves.py [--window W] [--out PREFIX] GROUP/NAME=JOB_DIR [GROUP/NAME=JOB_DIR ...]

Each argument names a job (its directory, e.g. hrl-data/jobs/job-1) and the group it
belongs to, the text before the first '/' (a setting; the rest names the seed). Each job's
`openloop_*` learner records (scripts/openloop_table.py) are averaged per window of W
learner updates (default 250), counted from the job's first record, so that a fine-tune
that starts at its checkpoint's step lines up with a job from scratch. Per group and window:
the mean and sd over the group's jobs (over seeds) of

- `openloop_change_corr`: correlation of the prior's predicted and the true change of the
  reward (holding the last reward scores 0);
- the ratio `openloop_reward_mae / persist_reward_mae` (of the window's means; below 1: the
  prior predicts the reward better than holding the last one).

A window counts only where every job of the group has records in it. Writes PREFIX.md
(a table: one row per group and window) and PREFIX.png (the two figures against the update,
the mean over seeds with a band of +- 1 sd); default PREFIX `openloop-curves`.
"""

import os
import statistics
import sys
from collections import OrderedDict

from PIL import Image, ImageDraw, ImageFont

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import openloop_table  # noqa: E402

FONT = "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf"
COLOURS = [(31, 119, 180), (214, 39, 40), (44, 160, 44), (255, 127, 14), (148, 103, 189),
           (140, 86, 75)]


def job_windows(job_dir, window):
    """{window end (updates since the job's first record): (change corr, MAE ratio)}."""
    rows = openloop_table.records(job_dir)
    if not rows:
        return {}
    first = rows[0]["step"]
    groups = {}
    for r in rows:
        end = ((r["step"] - first) // window + 1) * window
        groups.setdefault(end, []).append(r)
    out = {}
    for end, group in groups.items():
        s = openloop_table.summary(group)
        out[end] = (s["openloop_change_corr"], s["mae_ratio"])
    return out


def mean_sd(values):
    return statistics.fmean(values), (statistics.stdev(values) if len(values) > 1 else 0.0)


def curves(named, window):
    """{group: [(window end, jobs, (corr mean, sd), (ratio mean, sd))]}, groups in order."""
    jobs = OrderedDict()
    for name, job_dir in named:
        group = name.split("/", 1)[0]
        jobs.setdefault(group, []).append(job_windows(job_dir, window))
    out = OrderedDict()
    for group, windows in jobs.items():
        ends = sorted(set.intersection(*(set(w) for w in windows))) if windows else []
        out[group] = [
            (
                end,
                len(windows),
                mean_sd([w[end][0] for w in windows]),
                mean_sd([w[end][1] for w in windows]),
            )
            for end in ends
        ]
    return out


def table(data, window):
    lines = [
        f"Windows of {window} learner updates from each job's first record; mean ± sd over "
        "the group's jobs (seeds).",
        "",
        "| group | updates | jobs | open-loop change corr. | open-loop MAE / holding the reward |",
        "|---|---|---|---|---|",
    ]
    for group, points in data.items():
        for end, n, (c, cs), (r, rs) in points:
            lines.append(
                f"| {group} | {end - window}-{end} | {n} | {c:.2f} ± {cs:.2f} | {r:.2f} ± {rs:.2f} |"
            )
    return "\n".join(lines) + "\n"


def legend_rows(labels, measure, start, end):
    """The legend's entries placed in rows under the title: (row, x) of each label, a new
    row wherever the next entry would pass `end`."""
    places, row, x = [], 0, start
    for label in labels:
        entry = 34 + measure(label)
        if x > start and x + entry > end:
            row, x = row + 1, start
        places.append((row, x))
        x += entry + 24
    return places


def plot(data, path, title):
    width, panel, left, right, gap, bottom = 900, 300, 80, 30, 60, 60
    font = ImageFont.truetype(FONT, 14)
    small = ImageFont.truetype(FONT, 12)
    labels = [f"{group}: mean of {ps[0][1] if ps else 0} jobs, ± 1 sd"
              for group, ps in data.items()]
    places = legend_rows(labels, small.getlength, left, width - right)
    rows = 1 + max((r for r, _ in places), default=0)
    top = 72 + 18 * rows
    height = top + 2 * panel + gap + bottom
    img = Image.new("RGB", (width, height), "white")
    draw = ImageDraw.Draw(img)
    draw.text((left, 10), title, fill="black", font=font)
    points = [p for ps in data.values() for p in ps]
    x_max = max((p[0] for p in points), default=1)
    sx = lambda u: left + (width - left - right) * u / x_max
    figures = [
        ("open-loop change corr. (0: holding the reward)", 2, 0.0),
        ("open-loop reward MAE / holding the reward (below 1: better)", 3, 1.0),
    ]
    for k, (label, index, ref) in enumerate(figures):
        y0 = top + k * (panel + gap)
        lo = min([p[index][0] - p[index][1] for p in points] + [ref])
        hi = max([p[index][0] + p[index][1] for p in points] + [ref])
        pad = 0.05 * (hi - lo or 1.0)
        lo, hi = lo - pad, hi + pad
        sy = lambda v, y0=y0, lo=lo, hi=hi: y0 + panel * (hi - v) / (hi - lo)
        draw.rectangle([left, y0, width - right, y0 + panel], outline="black")
        draw.text((left, y0 - 20), label, fill="black", font=font)
        for i in range(6):
            v = lo + (hi - lo) * i / 5
            draw.line([left - 5, sy(v), left, sy(v)], fill="black")
            draw.text((left - 48, sy(v) - 7), f"{v:.2f}", fill="black", font=small)
        x = left
        while x < width - right:
            draw.line([x, sy(ref), min(x + 8, width - right), sy(ref)], fill=(90, 90, 90))
            x += 14
        for g, (group, ps) in enumerate(data.items()):
            colour = COLOURS[g % len(COLOURS)]
            light = tuple(int(c + (255 - c) * 0.78) for c in colour)
            band = [(sx(p[0]), sy(p[index][0] + p[index][1])) for p in ps]
            band += [(sx(p[0]), sy(p[index][0] - p[index][1])) for p in reversed(ps)]
            if len(band) > 2:
                draw.polygon(band, fill=light)
        for g, (group, ps) in enumerate(data.items()):
            colour = COLOURS[g % len(COLOURS)]
            line = [(sx(p[0]), sy(p[index][0])) for p in ps]
            if len(line) > 1:
                draw.line(line, fill=colour, width=3)
            for x, y in line:
                draw.ellipse([x - 2, y - 2, x + 2, y + 2], fill=colour)
    bottom_y = top + 2 * panel + gap
    step = next(s for s in (50, 100, 200, 250, 500, 1000, 2000, 5000, 10000) if x_max / s <= 8)
    for u in range(0, x_max + 1, step):
        draw.line([sx(u), bottom_y, sx(u), bottom_y + 5], fill="black")
        draw.text((sx(u) - 12, bottom_y + 8), f"{u}", fill="black", font=small)
    draw.text((width / 2 - 120, bottom_y + 28), "learner updates (end of window)",
              fill="black", font=font)
    # The legend in rows under the title, clear of the curves.
    for g, (label, (row, x)) in enumerate(zip(labels, places)):
        colour = COLOURS[g % len(COLOURS)]
        y = 42 + 18 * row
        draw.line([x, y, x + 28, y], fill=colour, width=3)
        draw.text((x + 34, y - 8), label, fill="black", font=small)
    img.save(path)


def main(argv):
    window, out, named = 250, "openloop-curves", []
    args = list(argv)
    while args:
        arg = args.pop(0)
        if arg in ("--window", "--out"):
            if not args:
                sys.exit(f"{arg} needs a value")
            value = args.pop(0)
            if arg == "--out":
                out = value
                continue
            try:
                window = int(value)
            except ValueError:
                sys.exit(f"--window: '{value}' is not a whole number")
            if window <= 0:
                sys.exit("--window must be positive")
        else:
            named.append(openloop_table.named_job(arg, "GROUP/NAME=JOB_DIR", __doc__))
    if not named:
        sys.exit(__doc__)
    data = curves(named, window)
    empty = [g for g, ps in data.items() if not ps]
    if empty:
        sys.exit(f"no window with openloop_* records in every job of: {', '.join(empty)}")
    with open(out + ".md", "w") as f:
        f.write(table(data, window))
    plot(data, out + ".png", "World model's open-loop reward prediction (prior, from step 4 of "
         "each sequence)")
    print(table(data, window), end="")


if __name__ == "__main__":
    main(sys.argv[1:])
