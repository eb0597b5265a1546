"""The aggregate box plots of a sweep (``out_dir/plots/*.png``)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

from mobman.experiments.sweep.plan import SweepDimension, SweepPlan, _is_number
from mobman.experiments.sweep.results import RunRecord
from mobman.viz.figures.load import MAX_PLOTTED


def _box_figure(plan: SweepPlan, records: Sequence[RunRecord], stat: str, path: Path) -> bool:
    """Box plots of ``stat`` per formation variable (and velocity error) per first-axis value.

    Returns False (nothing written) when there is no successful run or no swept dimension.
    """
    import numpy as np
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    ok = [r for r in records if r.ok]
    if not ok or not plan.dimensions:
        return False
    prefix = f"{stat}_"
    names = [k for k in ok[0].metrics if k.startswith(prefix)]
    if stat == "rms" and "velocity_error_rms_mean" in ok[0].metrics:
        names.append("velocity_error_rms_mean")
    if not names:
        return False
    # x: the first dimension that is not a seed; colour: the next one (seeds are pooled).
    named = [d for d in plan.dimensions if d.keys != ("seed",)] or list(plan.dimensions)
    first = named[0]
    hue = next((d for d in named[1:] if 1 < len(d.values) <= 6), None)

    def step_of(rec: RunRecord, dim: SweepDimension) -> int:
        return dim.values.index(tuple(rec.values[k] for k in dim.keys))

    n_hue = len(hue.values) if hue else 1
    ncols = min(5, len(names))
    nrows = math.ceil(len(names) / ncols)
    height_in = 2.6 * nrows + 0.9
    fig = Figure(figsize=(3.2 * ncols, height_in))
    fig.subplots_adjust(left=0.06, right=0.98, top=1 - 0.45 / height_in,
                        bottom=(0.75 if hue is not None else 0.45) / height_in,
                        wspace=0.35, hspace=0.45)
    FigureCanvasAgg(fig)
    colors = [f"C{i}" for i in range(n_hue)]
    width = 0.8 / n_hue
    for n, name in enumerate(names):
        ax = fig.add_subplot(nrows, ncols, n + 1)
        for h in range(n_hue):
            data, pos = [], []
            for i in range(len(first.values)):
                xs = [float(r.metrics[name]) for r in ok if step_of(r, first) == i
                      and (hue is None or step_of(r, hue) == h)
                      and _is_number(r.metrics.get(name)) and math.isfinite(r.metrics[name])
                      and abs(r.metrics[name]) <= MAX_PLOTTED]  # a box's range must not overflow
                if xs:
                    data.append(xs)
                    pos.append(i + (h - (n_hue - 1) / 2) * width)
            if data:
                bp = ax.boxplot(data, positions=pos, widths=0.9 * width, patch_artist=True,
                                manage_ticks=False)
                for patch in bp["boxes"]:
                    patch.set_facecolor(colors[h])
                    patch.set_alpha(0.6)
        ax.set_xticks(np.arange(len(first.values)))
        ax.set_xticklabels([first.step_label(i) for i in range(len(first.values))],
                           fontsize=8, rotation=30 if len(first.values) > 4 else 0)
        ax.set_title(name.removeprefix(prefix) if name.startswith(prefix) else name,
                     fontsize=9)
        ax.tick_params(labelsize=8)
        ax.grid(True, axis="y", alpha=0.3)
    if hue is not None:
        from matplotlib.patches import Patch

        handles = [Patch(facecolor=colors[h], alpha=0.6, label=hue.step_label(h))
                   for h in range(n_hue)]
        fig.legend(handles=handles, title=hue.label, loc="lower center",
                   ncols=n_hue, fontsize=8, title_fontsize=8)
    rest = [d.label for d in plan.dimensions if d is not hue and d is not first]
    across = f" (across {', '.join(rest)})" if rest else ""
    fig.suptitle(f"{stat.replace('_', ' ')} per {first.label}{across}, {len(ok)} runs",
                 fontsize=10)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    return True


def _aggregate_plots(plan: SweepPlan, records: Sequence[RunRecord], plots_dir: Path
                     ) -> tuple[Path, ...]:
    written = []
    for stat in ("rms", "max_after_transient"):
        path = plots_dir / f"{stat}_box.png"
        if _box_figure(plan, records, stat, path):
            written.append(path)
    return tuple(written)
