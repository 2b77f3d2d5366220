"""Issue 17's tables as one figure (``docs/results/tables/success.png``), for those who would rather look.

One panel per table: Table 1 and Table 3 at 100 demonstrations (KStar, ST-only, DP-EE, DP-J on the five Panda
tasks), Table 1 at 20 demonstrations, and ALOHA. Per task and policy a bar is the mean success over the
training seeds done, its dots the seeds themselves (100 evaluation episodes each); a short black line across a
bar is the paper's figure for that policy and task (Table 1, and Table 4's handover ablation for ST-only), and
on ALOHA ACT's published figure (dashed). A policy not run yet on a task has no bar and no line. The "overall"
group averages the five Panda tasks per training seed, over the seeds every task has. ``benchmarks/tables.py``
computes the numbers (the tables' own) and calls this file to draw them as it builds the tables.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import numpy as np

from kstar.benchmark import PAPER_ABLATION, PAPER_TABLE1, PUBLISHED_ALOHA

COLOURS = {"kstar": "#1f77b4", "st-only": "#9ecae1", "dp-ee": "#ff7f0e", "dp-j": "#7f7f7f"}


class Panel(NamedTuple):
    """One panel: a table's cells (``rates`` key ``name``), its groups of bars and what is drawn beside them."""

    name: str  # the table: panda100, panda20, aloha
    title: str
    groups: tuple[str, ...]  # the tasks, and "overall" where the table averages them
    policies: tuple[str, ...]
    demos: int
    published: dict[str, float] | None = None  # another method's published figure per task (a dashed line)

    def paper(self, policy: str, task: str) -> float | None:
        """The paper's figure for a bar (none where the panel shows another method's published figures)."""
        if self.published is not None:
            return None
        if policy == "st-only":
            return PAPER_ABLATION["st-only"] if (self.demos, task) == (100, "handover_item_easy") else None
        return PAPER_TABLE1.get(self.demos, {}).get(policy, {}).get(task)


def _draw(ax, panel: Panel, rates: dict[tuple[str, str], list[float]]):
    groups, width = panel.groups, 0.8 / len(panel.policies)
    for i, policy in enumerate(panel.policies):
        for g, task in enumerate(groups):
            vals = rates.get((policy, task), [])
            if not vals:  # not run yet: no bar, and no paper figure floating alone
                continue
            x = g - 0.4 + width * (i + 0.5)
            ax.bar(x, np.mean(vals), width * 0.92, color=COLOURS[policy])
            ax.plot([x] * len(vals), vals, "o", ms=2.5, color="black", zorder=3, clip_on=False)
            ref = panel.paper(policy, task)
            if ref is not None:
                ax.plot([x - width / 2, x + width / 2], [ref, ref], color="black", lw=1.6, zorder=4)
    for g, task in enumerate(groups):  # the other method's published figure, a line across the task's group
        if (ref := (panel.published or {}).get(task)) is not None:
            ax.plot([g - 0.4, g + 0.4], [ref, ref], "--", color="black", lw=1.0)
    ax.set_xticks(range(len(groups)))
    ax.set_xticklabels([t.replace("aloha_", "").replace("_", " ") for t in groups], fontsize=7)
    ax.set_xlim(-0.5, len(groups) - 0.5)
    ax.set_ylim(0, 103)
    ax.set_ylabel("success %", fontsize=8)
    ax.tick_params(axis="y", labelsize=7)
    ax.grid(axis="y", alpha=0.3)


def success_figure(
    rates: dict[str, dict[tuple[str, str], list[float]]],
    path: Path,
    panda: tuple[str, ...],
    aloha: tuple[str, ...],
    names: dict[str, str],
    note: str = "",
) -> Path:
    """Write the figure: ``rates[table][(policy, task)]`` the success in % per training seed, ``task`` one of
    ``panda`` or ``aloha`` or ``"overall"`` (``tables.figure_rates`` gives them, from the tables' own numbers);
    ``names``: each policy's name in the legend (``tables.NAMES``); ``note``: appended to the title (the commit
    the cells came from)."""
    import matplotlib  # plots only: matplotlib is slow to import

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # plots only: matplotlib is slow to import
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    fig = plt.figure(figsize=(11, 6.2))
    grid = fig.add_gridspec(2, 2, width_ratios=(6, 2.3))
    panels = (
        (Panel("panda100", "Tables 1 and 3: the five Panda tasks, 100 demonstrations", (*panda, "overall"),
               ("kstar", "st-only", "dp-ee", "dp-j"), 100), grid[0, :]),
        (Panel("panda20", "Table 1: 20 demonstrations", (*panda, "overall"), ("kstar", "dp-ee", "dp-j"), 20),
         grid[1, 0]),
        (Panel("aloha", "ALOHA, 50 demonstrations", aloha, ("kstar", "dp-ee"), 50, PUBLISHED_ALOHA), grid[1, 1]),
    )  # fmt: skip
    for panel, where in panels:
        ax = fig.add_subplot(where)
        _draw(ax, panel, rates.get(panel.name, {}))
        title = panel.title if rates.get(panel.name) else f"{panel.title} (no cell finished)"
        ax.set_title(title, fontsize=8)
    handles = [Patch(color=COLOURS[p], label=names[p]) for p in COLOURS]
    handles += [
        Line2D([], [], marker="o", ls="", ms=3, color="black", label="a training seed"),
        Line2D([], [], color="black", lw=1.6, label="the paper"),
        Line2D([], [], color="black", lw=1.0, ls="--", label="ACT, published"),
    ]
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=7, frameon=False)
    fig.suptitle(
        "Success over 100 evaluation episodes per cell, mean over training seeds (images, cpu preset"
        + (f", {note}" if note else "")
        + ")",
        fontsize=9,
    )
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, metadata={"Software": None})
    plt.close(fig)
    return path
