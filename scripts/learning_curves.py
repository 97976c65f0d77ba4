"""Plot and tabulate the point-reach learning benchmark (scripts/learning_curves.sh).

usage: learning_curves.py CSV PNG MD

The CSV has one row per evaluation: agent,seed,overrides,update,greedy_return,threshold,seconds.
The PNG shows the greedy return against the update, per agent the mean over its seeds with a
min-max band (a seed that stopped at the bar carries its last value forward, so the band
reads "solved or better"), and the bar as a dashed line. The Markdown table gives each
seed's updates-to-solve and each agent's median.
"""

import csv
import statistics
import sys
from collections import defaultdict

from PIL import Image, ImageDraw, ImageFont

COLOURS = {"dreamerv3": (31, 119, 180), "director": (214, 39, 40)}
FONT = "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf"


def read(path):
    runs = defaultdict(list)
    thresholds = {}
    with open(path) as f:
        for row in csv.DictReader(f):
            key = (row["agent"], int(row["seed"]))
            runs[key].append((int(row["update"]), float(row["greedy_return"])))
            thresholds[key] = float(row["threshold"])
    if not runs:
        sys.exit(f"{path}: no rows")
    return runs, thresholds


def solved_at(curve, threshold):
    return next((u for u, r in sorted(curve) if r >= threshold), None)


def band(curves):
    """Mean, min, max over seeds at every update any seed was evaluated at."""
    updates = sorted({u for c in curves for u, _ in c})
    out = []
    for u in updates:
        values = []
        for c in curves:
            seen = [r for cu, r in c if cu <= u]
            if seen:
                values.append(seen[-1])
        out.append((u, statistics.mean(values), min(values), max(values)))
    return out


def plot(runs, thresholds, path):
    width, height, left, right, top, bottom = 900, 560, 80, 30, 75, 70
    img = Image.new("RGB", (width, height), "white")
    draw = ImageDraw.Draw(img)
    font = ImageFont.truetype(FONT, 14)
    small = ImageFont.truetype(FONT, 12)
    by_agent = defaultdict(list)
    for (agent, _), curve in runs.items():
        by_agent[agent].append(sorted(curve))
    all_updates = [u for c in runs.values() for u, _ in c]
    all_returns = [r for c in runs.values() for _, r in c] + list(thresholds.values())
    x_max = max(all_updates)
    y_min, y_max = min(all_returns) - 0.5, max(all_returns) + 0.5
    sx = lambda u: left + (width - left - right) * u / x_max
    sy = lambda r: top + (height - top - bottom) * (y_max - r) / (y_max - y_min)
    draw.rectangle([left, top, width - right, height - bottom], outline="black")
    step = next(s for s in (50, 100, 200, 250, 500, 1000, 2000) if x_max / s <= 8)
    for u in range(0, x_max + 1, step):
        draw.line([sx(u), height - bottom, sx(u), height - bottom + 5], fill="black")
        draw.text((sx(u) - 12, height - bottom + 8), f"{u}", fill="black", font=small)
    for i in range(6):
        r = y_min + (y_max - y_min) * i / 5
        draw.line([left - 5, sy(r), left, sy(r)], fill="black")
        draw.text((left - 45, sy(r) - 7), f"{r:.1f}", fill="black", font=small)
    draw.text((width / 2 - 40, height - 35), "update", fill="black", font=font)
    draw.text((10, top - 25), "greedy return (mean of 32 episodes)", fill="black", font=font)
    # Bottom right: the curves rise from the bottom left toward the bar at the top.
    legend_x = width - right - 330
    legend_y = height - bottom - 18 * len(by_agent) - 10
    for agent, curves in sorted(by_agent.items()):
        colour = COLOURS.get(agent, (80, 80, 80))
        points = band(curves)
        light = tuple(int(c + (255 - c) * 0.75) for c in colour)
        polygon = [(sx(u), sy(hi)) for u, _, _, hi in points]
        polygon += [(sx(u), sy(lo)) for u, _, lo, _ in reversed(points)]
        if len(polygon) > 2:
            draw.polygon(polygon, fill=light)
        label = f"{agent}: mean of {len(curves)} seeds, min-max band"
        draw.line([legend_x, legend_y + 8, legend_x + 28, legend_y + 8], fill=colour, width=3)
        draw.text((legend_x + 34, legend_y), label, fill="black", font=small)
        legend_y += 18
    threshold = statistics.mean(thresholds.values())
    x = left
    while x < width - right:
        draw.line([x, sy(threshold), min(x + 8, width - right), sy(threshold)], fill="black")
        x += 14
    label = f"bar {threshold:.2f} (halfway from random to oracle)"
    box = draw.textbbox((left + 10, sy(threshold) + 4), label, font=small)
    draw.rectangle(box, fill="white")
    draw.text((left + 10, sy(threshold) + 4), label, fill="black", font=small)
    for agent, curves in sorted(by_agent.items()):
        colour = COLOURS.get(agent, (80, 80, 80))
        points = band(curves)
        draw.line([(sx(u), sy(m)) for u, m, _, _ in points], fill=colour, width=3)
    draw.text((left, 10), "Random-target point reach from pixels (tiny preset)", fill="black", font=font)
    img.save(path)


def table(runs, thresholds, path):
    lines = [
        "| agent | seed | updates to solve | best greedy return | bar |",
        "|---|---|---|---|---|",
    ]
    medians = []
    by_agent = defaultdict(list)
    for (agent, seed), curve in sorted(runs.items()):
        at = solved_at(curve, thresholds[(agent, seed)])
        by_agent[agent].append(at)
        best = max(r for _, r in curve)
        shown = str(at) if at is not None else f"not solved in {max(u for u, _ in curve)}"
        lines.append(f"| {agent} | {seed} | {shown} | {best:.2f} | {thresholds[(agent, seed)]:.2f} |")
    for agent, values in sorted(by_agent.items()):
        solved = [v for v in values if v is not None]
        median = statistics.median(solved) if len(solved) == len(values) else None
        medians.append(
            f"- {agent}: {len(solved)} of {len(values)} seeds solved"
            + (f", median updates to solve {median:.0f}" if median is not None else "")
        )
    with open(path, "w") as f:
        f.write("\n".join(lines + [""] + medians) + "\n")


def main():
    if len(sys.argv) != 4:
        sys.exit(__doc__)
    runs, thresholds = read(sys.argv[1])
    plot(runs, thresholds, sys.argv[2])
    table(runs, thresholds, sys.argv[3])
    print(open(sys.argv[3]).read(), end="")


if __name__ == "__main__":
    main()
