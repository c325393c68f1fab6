"""Draw the training pipeline of featrecon (Depth-VO-Feat) into docs/figures/pipeline.png.

    python docs/figures/make_pipeline.py [--out docs/figures/pipeline.png]

Three lanes, one per view: the temporal live view I_L,t1 (top), the reference I_L,t2
(middle; t2 = t+1 in the code's batch schema) and the stereo live view I_R,t2 (bottom).
The depth CNN predicts D of the reference, the VO CNN the pose T_t2->t1, the stereo
transform is known from the calibration; each live view (and its features F) is warped
into the reference frame and compared with it. The feature plugin F is drawn in its own
colour wherever it plugs in. Needs matplotlib only.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import FancyArrowPatch, FancyBboxPatch  # noqa: E402

W, H = 16.7, 10.4  # canvas in drawing units
COL = {"A": 1.35, "B": 4.15, "C": 7.0, "D": 10.1, "E": 14.3}
ROW = {"top": 8.6, "vo": 7.05, "mid": 5.6, "stereo_T": 4.15, "bot": 2.75}

STYLE = {
    "image": dict(fc="#e8eef7", ec="#3b5b8c"),
    "net": dict(fc="#dff0d8", ec="#3c763d"),
    "data": dict(fc="#ffffff", ec="#555555"),
    "known": dict(fc="#f5f5f5", ec="#777777", ls="--"),
    "warp": dict(fc="#fcf3e3", ec="#a06a00"),
    "loss": dict(fc="#f9e0e0", ec="#a94442"),
    "total": dict(fc="#f2d0d0", ec="#7a1f1f"),
    "plugin": dict(fc="#efe0fa", ec="#6f2da8"),
}


def box(ax, x, y, w, h, text, kind, size=10.5, weight="normal", spacing=1.35):
    st = STYLE[kind]
    ax.add_patch(FancyBboxPatch((x - w / 2, y - h / 2), w, h, boxstyle="round,pad=0.02,rounding_size=0.12",
                                fc=st["fc"], ec=st["ec"], lw=1.6 if kind != "plugin" else 2.2,
                                ls=st.get("ls", "-"), zorder=2))
    ax.text(x, y, text, ha="center", va="center", fontsize=size, weight=weight, zorder=3, linespacing=spacing)
    return dict(x=x, y=y, w=w, h=h)


def edge(b, side, t=0.5):
    """A point on a box's side; t runs left->right (top/bottom) or bottom->top (left/right)."""
    x0, y0 = b["x"] - b["w"] / 2, b["y"] - b["h"] / 2
    if side == "top":
        return (x0 + t * b["w"], y0 + b["h"])
    if side == "bottom":
        return (x0 + t * b["w"], y0)
    if side == "left":
        return (x0, y0 + t * b["h"])
    return (x0 + b["w"], y0 + t * b["h"])


def arrow(ax, p, q, label=None, color="#333333", label_at=0.5, dx=0.0, dy=0.18, size=9.5, ha="center"):
    ax.add_patch(FancyArrowPatch(p, q, arrowstyle="-|>", mutation_scale=14, lw=1.4, color=color,
                                 shrinkA=0, shrinkB=0, zorder=1))
    if label:
        lx, ly = p[0] + label_at * (q[0] - p[0]) + dx, p[1] + label_at * (q[1] - p[1]) + dy
        ax.text(lx, ly, label, ha=ha, va="center", fontsize=size, color=color, zorder=3,
                bbox=dict(fc="white", ec="none", pad=0.6, alpha=0.9))


def draw(out: Path) -> None:
    fig = plt.figure(figsize=(W * 0.8, H * 0.8), dpi=150)
    ax = fig.add_axes([0, 0, 1, 1])
    ax.set_xlim(0, W)
    ax.set_ylim(0, H)
    ax.axis("off")
    A, B, C, D, E = (COL[k] for k in "ABCDE")
    purple = STYLE["plugin"]["ec"]

    ax.text(W / 2, H - 0.38, "featrecon training step (Zhan et al., CVPR 2018): reference $I_{L,t2}$, "
            "live views $I_{L,t1}$ (temporal) and $I_{R,t2}$ (stereo)", ha="center", va="center",
            fontsize=13, weight="bold")

    # inputs
    i_t1 = box(ax, A, ROW["top"], 2.3, 1.0, "$I_{L,t1}$\nlive, temporal", "image")
    i_ref = box(ax, A, ROW["mid"], 2.3, 1.0, "$I_{L,t2}$\nreference", "image", weight="bold")
    i_r = box(ax, A, ROW["bot"], 2.3, 1.0, "$I_{R,t2}$\nlive, stereo", "image")

    # networks and the plugin on the live lanes
    f_t = box(ax, B, ROW["top"], 1.1, 0.8, "$F$", "plugin", size=13, weight="bold")
    vo = box(ax, B, ROW["vo"], 2.2, 0.85, "VO CNN", "net", weight="bold")
    dn = box(ax, B, ROW["mid"], 2.2, 0.85, "depth CNN", "net", weight="bold")
    f_s = box(ax, B, ROW["bot"], 1.1, 0.8, "$F$", "plugin", size=13, weight="bold")

    # what they give
    pose = box(ax, C, ROW["vo"], 2.3, 0.85, "pose $T_{t2\\to t1}$", "data")
    depth = box(ax, C, ROW["mid"], 2.3, 0.85, "depth $D$ of $I_{L,t2}$", "data")
    stereo = box(ax, C, ROW["stereo_T"], 2.5, 0.95, "stereo $T_{L\\to R}$\nknown (calibration)", "known")

    # warps (view synthesis)
    warp_t = box(ax, D, ROW["top"], 3.0, 1.15, "warp into $I_{L,t2}$'s frame\n"
                 "$\\hat I_t,\\ \\hat F_t$ = $I_{L,t1}$, $F(I_{L,t1})$ sampled\nat $K\\,T_{t2\\to t1}\\,D\\,K^{-1}p$",
                 "warp", size=9.5, spacing=1.55)
    warp_s = box(ax, D, ROW["bot"], 3.0, 1.15, "warp into $I_{L,t2}$'s frame\n"
                 "$\\hat I_s,\\ \\hat F_s$ = $I_{R,t2}$, $F(I_{R,t2})$ sampled\nat $K_R\\,T_{L\\to R}\\,D\\,K^{-1}p$",
                 "warp", size=9.5, spacing=1.55)
    l_ds = box(ax, D, ROW["mid"], 3.0, 0.95, "$L_{\\mathrm{ds}} = \\sum |\\partial D^{-1}|\\,e^{-|\\partial I_{L,t2}|}$\n"
               "edge-aware smoothness", "loss", size=10)

    # losses
    l_t = box(ax, E, ROW["top"], 3.9, 1.15, "temporal view\n$L_{\\mathrm{ir},t} = |I_{L,t2} - \\hat I_t|_1$\n"
              "$L_{\\mathrm{fr},t} = |F(I_{L,t2}) - \\hat F_t|_1$", "loss", size=10, spacing=1.6)
    l_s = box(ax, E, ROW["bot"], 3.9, 1.15, "stereo view\n$L_{\\mathrm{ir},s} = |I_{L,t2} - \\hat I_s|_1$\n"
              "$L_{\\mathrm{fr},s} = |F(I_{L,t2}) - \\hat F_s|_1$", "loss", size=10, spacing=1.6)
    total = box(ax, E, ROW["mid"], 3.9, 1.3, "$L = 1\\cdot L_{\\mathrm{ir}} + 0.1\\cdot L_{\\mathrm{fr}} + 10\\cdot L_{\\mathrm{ds}}$\n"
                "$L_{\\mathrm{ir}} = L_{\\mathrm{ir},s} + L_{\\mathrm{ir},t}$,  $L_{\\mathrm{fr}} = L_{\\mathrm{fr},s} + L_{\\mathrm{fr},t}$\n(loss.terms: ir 1, fr 0.1, ds 10)",
                "total", size=10, spacing=1.5)

    # top lane: temporal live view
    arrow(ax, edge(i_t1, "right"), edge(f_t, "left"))
    arrow(ax, edge(f_t, "right"), edge(warp_t, "left"), "$I_{L,t1}$ and $F(I_{L,t1})$", dy=0.22)
    arrow(ax, edge(i_t1, "bottom", 0.75), edge(vo, "left", 0.75))
    arrow(ax, edge(i_ref, "top", 0.75), edge(vo, "left", 0.25))
    arrow(ax, edge(vo, "right"), edge(pose, "left"))
    arrow(ax, edge(pose, "right", 0.7), edge(warp_t, "bottom", 0.25))
    arrow(ax, edge(warp_t, "right"), edge(l_t, "left"))

    # middle lane: reference
    arrow(ax, edge(i_ref, "right"), edge(dn, "left"))
    arrow(ax, edge(dn, "right"), edge(depth, "left"))
    arrow(ax, edge(depth, "right", 0.8), edge(warp_t, "bottom", 0.72))
    arrow(ax, edge(depth, "right", 0.2), edge(warp_s, "top", 0.72))
    arrow(ax, edge(depth, "right"), edge(l_ds, "left"))
    arrow(ax, edge(l_ds, "right"), edge(total, "left"))
    arrow(ax, edge(l_t, "bottom"), edge(total, "top"))
    arrow(ax, edge(l_s, "top"), edge(total, "bottom"))

    # bottom lane: stereo live view
    arrow(ax, edge(i_r, "right"), edge(f_s, "left"))
    arrow(ax, edge(f_s, "right"), edge(warp_s, "left"), "$I_{R,t2}$ and $F(I_{R,t2})$", dy=-0.24)
    arrow(ax, edge(stereo, "right", 0.3), edge(warp_s, "top", 0.25))
    arrow(ax, edge(warp_s, "right"), edge(l_s, "left"))

    # the plugin legend
    leg = box(ax, W / 2, 0.85, W - 0.6, 1.25,
              "$F$ = the feature plugin, where featrecon plugs in a dense descriptor:  "
              "featrecon train --feature NAME\n"
              "rgb,  imagenet_conv1,  weerasekera_nyuv2 / weerasekera_kitti,  depth_decoder,  census "
              "(examples/featrecon-census),  or your own (featrecon_register_features)\n"
              "one call on all three images;  $F(I_{L,t2})$ is the target of $L_{\\mathrm{fr}}$;  "
              "without --feature the $L_{\\mathrm{fr}}$ terms drop out", "plugin", size=10)
    ax.text(leg["x"] - leg["w"] / 2 + 0.1, leg["y"] + leg["h"] / 2 + 0.22, "trained: depth CNN, VO CNN;  "
            "F frozen unless its plugin is trainable;  t2 = t+1 (ref), t1 = t", ha="left", va="center",
            fontsize=9.5, color="#444444")
    ax.text(f_t["x"], f_t["y"] + 0.62, "plugin", ha="center", fontsize=9, color=purple)
    ax.text(f_s["x"], f_s["y"] - 0.62, "plugin", ha="center", fontsize=9, color=purple)

    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=150)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "pipeline.png")
    args = ap.parse_args(argv)
    draw(args.out)
    print(args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
