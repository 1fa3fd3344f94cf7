"""Draw the sensor graph as a PNG with matplotlib (Graphviz is not required): a layered left-to-right layout."""
from __future__ import annotations

from pathlib import Path

from mks.sensors.logical import LogicalSensor
from mks.sensors.physical import PhysicalSensor


def layers(kernel) -> dict[str, int]:
    """Layer of each sensor: 0 for physical sensors, else one more than its deepest input (over all alternates)."""
    depth: dict[str, int] = {}
    for n in kernel.topological_order():
        s = kernel.sensors[n]
        deps = [d for d in s.dependencies() if d in depth]
        depth[n] = 0 if isinstance(s, PhysicalSensor) or not deps else 1 + max(depth[d] for d in deps)
    return depth


def draw_graph(kernel, path: str | Path, *, dpi: int = 120) -> Path:
    """Write the sensor graph to ``path`` (PNG): physical sensors as shaded boxes, logical sensors as rounded
    boxes with their program, primary inputs as solid arrows, alternates as dashed ones, non-operational sensors
    in grey, models as notes beside their sensor."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    depth = layers(kernel)
    cols: dict[int, list[str]] = {}
    for n, d in depth.items():
        cols.setdefault(d, []).append(n)
    model_col = max(depth.values(), default=0) + 1
    models = list(kernel.models.items())
    height = max([len(v) for v in cols.values()] + [len(models), 1])
    pos = {}
    for d, names in cols.items():
        for i, n in enumerate(names):
            pos[n] = (d * 3.2, (len(names) - 1) / 2 - i)
    for i, (mn, _) in enumerate(models):
        pos[f"model:{mn}"] = (model_col * 3.2, (len(models) - 1) / 2 - i)
    fig, ax = plt.subplots(figsize=(2.6 * (model_col + 1), 1.1 * height + 1))
    ax.set_axis_off()

    def arrow(a, b, dashed=False, label="", bend=0.0):
        (x0, y0), (x1, y1) = pos[a], pos[b]
        ax.annotate("", xy=(x1 - 1.0, y1), xytext=(x0 + 1.0, y0),
                    arrowprops=dict(arrowstyle="->", linestyle="--" if dashed else "-", color="0.3",
                                    connectionstyle=f"arc3,rad={bend}"))
        if label:
            ax.text((x0 + x1) / 2, (y0 + y1) / 2 + 0.12 + 0.5 * bend, label, fontsize=7, ha="center",
                    color="0.3")

    for n, s in kernel.sensors.items():
        if isinstance(s, LogicalSensor):
            for k, alt in enumerate(s.alternates):
                for src in alt.sources:
                    if src in pos:
                        arrow(src, n, dashed=k > 0, label=f"alt {k}" if k else "", bend=0.25 * k)
    for mn, m in models:
        if m.sensor in pos:
            arrow(m.sensor, f"model:{mn}", dashed=True)
    for n, s in kernel.sensors.items():
        x, y = pos[n]
        phys = isinstance(s, PhysicalSensor)
        text = n if phys else f"{n}\n{s.primary.program.name}"
        colour = "0.6" if not s.operational else "black"
        ax.text(x, y, text, ha="center", va="center", fontsize=9, color=colour,
                bbox=dict(boxstyle="square" if phys else "round", fc="#dce9f7" if phys else "white",
                          ec=colour, ls="--" if not s.operational else "-"))
    for mn, m in models:
        x, y = pos[f"model:{mn}"]
        ax.text(x, y, f"{mn}\n({m.kind} model)", ha="center", va="center", fontsize=8,
                bbox=dict(boxstyle="sawtooth", fc="#fff6d5", ec="0.4"))
    xs = [p[0] for p in pos.values()]
    ys = [p[1] for p in pos.values()]
    ax.set_xlim(min(xs) - 1.5, max(xs) + 1.5)
    ax.set_ylim(min(ys) - 0.8, max(ys) + 0.8)
    path = Path(path)
    fig.savefig(path, dpi=dpi, bbox_inches="tight")
    plt.close(fig)
    return path
