"""Pictures of foot contacts: the report's Figure 4, and a 3-D GLB view.

Figure 4 of the report scatters the height of the four MMM foot joints over time, each
sample red when labelled "in contact" and blue when not. :func:`contact_plot_data` prepares
exactly the arrays that are drawn (so a test can compare them with the shard), and
:func:`plot_contacts` draws one motion or a grid of motions to PNG, SVG or PDF.

Inputs are shard records (anything with ``.id``, ``.mmm_joints``, ``.contacts``,
``.foot_heights``, ``.texts`` and ``.attrs``, e.g. from :func:`contactprep.open_shards`) or
generated motions (:func:`motion_plot_data`: MMM joints in millimetres, y up, plus contact
probabilities). :func:`export_glb` writes frames of a motion as a glTF binary (needs the
optional ``trimesh``: ``pip install 'contactprep[glb]'``). :func:`plot_clean_feet` draws a
generated motion's foot heights and speeds before and after
:func:`contactprep.cleanup.clean_feet`.

Figures are drawn on a bare :class:`matplotlib.figure.Figure` with the Agg canvas, so
nothing here touches pyplot's global state or needs a display.
"""
from __future__ import annotations

import random
import textwrap
from pathlib import Path

import numpy as np

from contactprep.cleanup import CONTACT_THRESHOLD
from contactprep.io import InputError, atomic_output
from contactprep.io.kitml import KITML_FPS
from contactprep.skeletons import (
    FOOT_JOINTS,
    FOOT_LABELS,
    FOOT_MMM_INDICES,
    FOOT_SMPL_INDICES,
    MMM_BONES,
    MMM_UNITS_PER_METRE,
    MODEL_FPS,
    N_MMM,
    SMPL_FOOT_LABELS,
)

# The report's colours: red in contact, blue not.
CONTACT_COLOUR = "#d62728"
FREE_COLOUR = "#1f77b4"
FIGURE_FORMATS = {".png": "png", ".svg": "svg", ".pdf": "pdf"}
LAYOUTS = ("panels", "overlay")


# --------------------------------------------------------------------------- plot data

def contact_plot_data(record, fps=None) -> dict:
    """The arrays drawn for one shard record (the shard's own values, not recomputed).

    ``record`` is any object with ``.id``, ``.contacts`` (T, 4), ``.foot_heights`` (T, 4)
    and ``.texts``; ``fps`` is the rate of its frames, default the record's own
    ``attrs['fps']`` (HumanML3D records: 20) or else the KIT-ML timeline's 100 Hz (KIT-ML
    shards store labels on the KIT-ML frames).

    Returns a dict: ``id`` str, ``times`` (T,) float64 seconds (frame / fps), ``heights``
    (T, 4) metres above the labelling floor (= ``record.foot_heights``), ``contacts`` (T, 4)
    bool, ``joints`` (the FOOT_JOINTS names; "SMPL 7" .. for HumanML3D records, which keep
    the SMPL joints), ``labels`` (left heel, right heel, left toe, right toe; ankles for
    HumanML3D), ``title`` (the first description, or "(no description)"), ``fps`` float,
    ``caption`` (id and rate, printed under the time axis).
    """
    if fps is None:
        fps = (getattr(record, "attrs", None) or {}).get("fps") or KITML_FPS
    fps = float(fps)
    if not fps > 0:
        raise ValueError(f"fps must be > 0, got {fps}")
    heights = np.asarray(record.foot_heights)
    contacts = np.asarray(record.contacts)
    ident = str(record.id)
    if heights.ndim != 2 or heights.shape[1] != len(FOOT_JOINTS):
        raise ValueError(f"{ident}: foot_heights has shape {heights.shape}, expected (T, 4)")
    if contacts.shape != heights.shape:
        raise ValueError(f"{ident}: contacts has shape {contacts.shape}, "
                         f"foot_heights {heights.shape}; they must match")
    texts = list(record.texts or [])
    smpl = (getattr(record, "attrs", None) or {}).get("dataset") == "humanml3d"
    return {
        "id": ident,
        "times": np.arange(len(heights), dtype=np.float64) / fps,
        "heights": heights,
        "contacts": contacts.astype(bool),
        "joints": tuple(f"SMPL {i}" for i in FOOT_SMPL_INDICES) if smpl else FOOT_JOINTS,
        "labels": SMPL_FOOT_LABELS if smpl else FOOT_LABELS,
        "title": texts[0] if texts else "(no description)",
        "fps": fps,
        "caption": f"id {ident}, {fps:g} fps",
    }


def foot_heights_from_joints(joints_mm) -> tuple[np.ndarray, float]:
    """Heights of the four foot joints above the motion's own floor.

    ``joints_mm`` (T, 21, 3) MMM joints in millimetres, y up. Generated motions carry no
    floor, so the floor is taken as the lowest foot joint over the whole motion (the min of
    the four foot joints' y over all frames): the lowest foot sample sits at height 0.

    Returns ``(heights (T, 4) float64 metres in FOOT_JOINTS order, floor_m float)``.
    """
    j = np.asarray(joints_mm, dtype=np.float64)
    if j.ndim != 3 or j.shape[1:] != (N_MMM, 3):
        raise ValueError(f"joints have shape {j.shape}, expected (T, {N_MMM}, 3)")
    if len(j) == 0:
        raise ValueError("joints have no frames")
    if not np.isfinite(j).all():
        raise ValueError("joints contain NaN or Inf")
    y = j[:, list(FOOT_MMM_INDICES), 1] / MMM_UNITS_PER_METRE
    floor = float(y.min())
    return y - floor, floor


def motion_plot_data(joints_mm, contact_probs=None, *, fps=MODEL_FPS,
                     title="generated motion", ident="generated",
                     threshold=CONTACT_THRESHOLD) -> dict:
    """The arrays drawn for a generated motion; same keys as :func:`contact_plot_data`.

    ``joints_mm`` (T, 21, 3) MMM millimetres, y up; ``contact_probs`` (T, 4) predicted
    contact probabilities in FOOT_JOINTS order, thresholded at ``threshold`` (>= is
    contact), or None (a model trained without contacts: every sample drawn "not in
    contact"). Heights as :func:`foot_heights_from_joints` (floor = lowest foot sample).
    ``fps`` is the motion's frame rate (12.5 for this toolkit's generated motions).
    """
    heights, floor = foot_heights_from_joints(joints_mm)
    if contact_probs is None:
        contacts = np.zeros(heights.shape, dtype=bool)
    else:
        p = np.asarray(contact_probs, dtype=np.float64)
        if p.shape != heights.shape:
            raise ValueError(f"contact probabilities have shape {p.shape}, "
                             f"expected {heights.shape} (one row per frame, 4 foot joints)")
        contacts = p >= threshold
    fps = float(fps)
    if not fps > 0:
        raise ValueError(f"fps must be > 0, got {fps}")
    return {
        "id": str(ident),
        "times": np.arange(len(heights), dtype=np.float64) / fps,
        "heights": heights,
        "contacts": contacts,
        "joints": FOOT_JOINTS,
        "labels": FOOT_LABELS,
        "title": title,
        "fps": fps,
        "caption": f"{ident}, {fps:g} fps, floor = lowest foot sample",
        "floor_m": floor,
    }


def load_motion_npy(joints_path, contacts_path=None):
    """Read a generated motion: ``(joints (T, 21, 3) mm y up, probs (T, 4) or None)``.

    Raises :class:`InputError` naming the file when a file is missing or has the wrong shape.
    """
    joints = _load_npy(joints_path)
    if joints.ndim != 3 or joints.shape[1:] != (N_MMM, 3) or len(joints) == 0:
        raise InputError(joints_path, f"joints have shape {joints.shape}, expected (T, {N_MMM}, 3)")
    if not np.isfinite(joints).all():
        raise InputError(joints_path, "joints contain NaN or Inf")
    probs = None
    if contacts_path is not None:
        probs = _load_npy(contacts_path)
        if probs.shape != (len(joints), len(FOOT_JOINTS)):
            raise InputError(contacts_path, f"contacts have shape {probs.shape}, expected "
                                            f"({len(joints)}, 4) to match {Path(joints_path).name}")
    return joints, probs


def _load_npy(path):
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "file not found")
    try:
        arr = np.load(path, allow_pickle=False)
    except (ValueError, OSError) as err:
        raise InputError(path, f"not a readable .npy array ({err})") from None
    if not isinstance(arr, np.ndarray) or not np.issubdtype(arr.dtype, np.number):
        raise InputError(path, "expected a numeric .npy array")
    return arr


def pick_ids(ids, n, seed=0) -> list[str]:
    """``n`` distinct ids drawn at random (repeatably for a seed), in sorted order.

    All ids when there are fewer than ``n``. The draw is from the sorted ids, so it does
    not depend on the order the index lists them in.
    """
    if n < 1:
        raise ValueError(f"need at least 1 id, got {n}")
    pool = sorted(str(i) for i in ids)
    if not pool:
        raise ValueError("there are no ids to draw from")
    return sorted(random.Random(seed).sample(pool, min(n, len(pool))))


# --------------------------------------------------------------------------- figure

def figure_format(path) -> str:
    """'png', 'svg' or 'pdf' from the extension of ``path``; ValueError for any other."""
    path = Path(path)
    fmt = FIGURE_FORMATS.get(path.suffix.lower())
    if fmt is None:
        raise ValueError(f"{path}: unknown figure format {path.suffix!r}; "
                         f"use one of {', '.join(FIGURE_FORMATS)}")
    return fmt


def plot_contacts(records, out_path, *, layout="panels", fps=None, dpi=130) -> Path:
    """Draw the report's Figure 4 for one or more motions; returns the path written.

    ``records``: one item or a list; each a shard record (see :func:`contact_plot_data`,
    drawn at ``fps``) or a dict already made by :func:`contact_plot_data` /
    :func:`motion_plot_data`. Several motions are laid out on a grid, one cell each.
    ``layout="panels"``: four panels per motion (left heel, right heel, left toe, right
    toe) sharing the time and height axes; ``"overlay"``: the four joints in one panel,
    told apart by marker shape (legend). Every sample is red in contact, blue not; the
    dashed line is the floor (height 0); the title is the first description.
    The format follows the extension of ``out_path``: .png, .svg or .pdf. Written to a
    temporary file and renamed into place.
    """
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    if layout not in LAYOUTS:
        raise ValueError(f"layout must be one of {LAYOUTS}, got {layout!r}")
    out_path = Path(out_path)
    fmt = figure_format(out_path)
    items = records if isinstance(records, (list, tuple)) else [records]
    if not items:
        raise ValueError("nothing to plot: no records given")
    data = [r if isinstance(r, dict) else contact_plot_data(r, fps=fps) for r in items]

    n = len(data)
    ncols = 1 if n == 1 else min(3, int(np.ceil(np.sqrt(n))))
    nrows = int(np.ceil(n / ncols))
    cell_w, cell_h = (9.0, 6.4) if layout == "panels" else (9.0, 4.2)
    if n > 1:
        cell_w, cell_h = cell_w * 0.72, cell_h * 0.82
    fig = Figure(figsize=(cell_w * ncols, cell_h * nrows + 0.5), layout="constrained")
    cells = np.atleast_1d(fig.subfigures(nrows, ncols, squeeze=False).ravel())
    title_width = int(cell_w * 9)
    for cell in cells[n:]:
        cell.set_visible(False)
    for cell, d in zip(cells, data):
        _draw_cell(cell, d, layout, title_width, many=n > 1)

    legend = [Line2D([], [], ls="", marker="o", color=CONTACT_COLOUR, label="in contact"),
              Line2D([], [], ls="", marker="o", color=FREE_COLOUR, label="not in contact"),
              Line2D([], [], ls="--", color="0.2", lw=1, label="floor (height 0)")]
    ncol = len(legend)
    if layout == "overlay":
        # Two rows (colours, then marker shapes); matplotlib fills legend columns first.
        shapes = [Line2D([], [], ls="", marker=m, color="0.35", label=lab)
                  for m, lab in zip(_MARKERS, data[0]["labels"])]
        blank = Line2D([], [], ls="", label=" ")
        colours = legend + [blank]
        legend = [h for pair in zip(colours, shapes) for h in pair]
        ncol = 4
    fig.legend(handles=legend, loc="outside lower center", ncol=ncol, frameon=False)
    return _save_figure(fig, out_path, fmt, dpi)


_MARKERS = ("o", "s", "^", "v")


def _draw_cell(cell, d, layout, title_width, many):
    times, heights, contacts = d["times"], d["heights"], d["contacts"]
    colours = np.where(contacts, CONTACT_COLOUR, FREE_COLOUR)
    size = 14 if len(times) < 400 else 7
    title = f"\u201c{d['title']}\u201d"
    if many:  # auditing a run: the id leads, to find the motion again
        title = f"{d['id']}: {title}"
    title = textwrap.fill(title, title_width)
    cell.suptitle(title, fontsize=11 if many else 13)
    n_contact = contacts.mean(axis=0) * 100 if len(times) else np.zeros(4)
    caption = d.get("caption") or f"id {d['id']}, {d['fps']:g} fps"
    # Shared height axis from the floor line (or the lowest sample) to 25% above the top,
    # leaving a band where the per-joint contact share is printed.
    lo = min(0.0, float(np.nanmin(heights))) if heights.size else 0.0
    hi = max(float(np.nanmax(heights)) if heights.size else 0.0, lo + 0.01)
    ylim = (lo - 0.04 * (hi - lo), hi + 0.25 * (hi - lo))
    if layout == "panels":
        axes = cell.subplots(4, 1, sharex=True, sharey=True)
        for k, ax in enumerate(axes):
            ax.plot(times, heights[:, k], color="0.75", lw=0.8, zorder=1)
            ax.scatter(times, heights[:, k], c=colours[:, k], s=size, lw=0, zorder=2)
            ax.axhline(0.0, color="0.2", ls="--", lw=1, zorder=0)
            ax.set_ylabel(f"{d['labels'][k]}\n({d['joints'][k]})", fontsize=9)
            ax.text(0.995, 0.96, f"{n_contact[k]:.0f}% in contact", transform=ax.transAxes,
                    ha="right", va="top", fontsize=8, color="0.3")
            ax.grid(alpha=0.25)
            ax.tick_params(labelsize=8)
        axes[0].set_ylim(*ylim)
        axes[-1].set_xlabel(f"time (s)   \u00b7   {caption}", fontsize=9)
        cell.supylabel("height above floor (m)", fontsize=9)
    else:
        ax = cell.subplots(1, 1)
        for k in range(heights.shape[1]):
            ax.plot(times, heights[:, k], color="0.8", lw=0.7, zorder=1)
            ax.scatter(times, heights[:, k], c=colours[:, k], s=size * 1.4, lw=0,
                       marker=_MARKERS[k], zorder=2)
        ax.axhline(0.0, color="0.2", ls="--", lw=1, zorder=0)
        ax.set_ylabel("height above floor (m)", fontsize=9)
        ax.set_xlabel(f"time (s)   \u00b7   {caption}", fontsize=9)
        ax.grid(alpha=0.25)
        ax.tick_params(labelsize=8)


def _save_figure(fig, out_path, fmt, dpi):
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    return _write_atomic(out_path, lambda fh: fig.savefig(fh, format=fmt, dpi=dpi))


def _write_atomic(out_path, write):
    """Call ``write(binary file)`` on a temporary file beside ``out_path``, then rename it."""
    out_path = Path(out_path)
    with atomic_output(out_path) as tmp, open(tmp, "wb") as fh:
        write(fh)
    return out_path


# --------------------------------------------------------------------------- clean-up

def clean_feet_figure(joints_mm, contact_probs, *, cleaned_mm=None, fps=MODEL_FPS,
                      threshold=CONTACT_THRESHOLD, title="generated motion"):
    """A generated motion before and after :func:`contactprep.cleanup.clean_feet`.

    ``joints_mm`` (T, 21, 3) MMM millimetres, y up; ``contact_probs`` (T, 4) predicted
    probabilities in FOOT_JOINTS order (contact when >= ``threshold``); ``cleaned_mm``
    (T, 21, 3) or None (then ``clean_feet(joints_mm, contact_probs, threshold=threshold,
    fps=fps)``). Returns a bare :class:`~matplotlib.figure.Figure` with a 2 x 2 grid of
    axes: row 0 foot heights (m above the raw motion's lowest foot sample, the same floor
    for both columns), row 1 foot speeds (m/s, central differences), column 0 before and
    column 1 after; each axes draws the four foot joints (marker shape per joint, as in the
    overlay layout) red in contact and blue not, and each speed axes says the
    contact-weighted speed (mean over frames of prob x speed, summed over the four joints).
    Metres are physical (MMM units / 640), as in the other plots.
    """
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    from contactprep.cleanup import clean_feet, contact_weighted_speed, foot_speeds

    raw = np.asarray(joints_mm, dtype=np.float64)
    heights_raw, floor = foot_heights_from_joints(raw)
    probs = np.asarray(contact_probs, dtype=np.float64)
    if probs.shape != heights_raw.shape:
        raise ValueError(f"contact probabilities have shape {probs.shape}, "
                         f"expected {heights_raw.shape} (one row per frame, 4 foot joints)")
    clean = (clean_feet(raw, probs, threshold=threshold, fps=fps) if cleaned_mm is None
             else np.asarray(cleaned_mm, dtype=np.float64))
    if clean.shape != raw.shape:
        raise ValueError(f"cleaned joints have shape {clean.shape}, expected {raw.shape}")
    contacts = probs >= threshold
    colours = np.where(contacts, CONTACT_COLOUR, FREE_COLOUR)
    times = np.arange(len(raw), dtype=np.float64) / float(fps)
    rows = []
    for j in (raw, clean):
        height = j[:, list(FOOT_MMM_INDICES), 1] / MMM_UNITS_PER_METRE - floor
        speed = foot_speeds(j, fps) / MMM_UNITS_PER_METRE
        cws = float(contact_weighted_speed(j, probs, fps).sum() / MMM_UNITS_PER_METRE)
        rows.append((height, speed, cws))

    fig = Figure(figsize=(11.0, 6.4), layout="constrained")
    axes = fig.subplots(2, 2, sharex=True, sharey="row")
    fig.suptitle(textwrap.fill(f"\u201c{title}\u201d: feet before and after clean-up", 100),
                 fontsize=12)
    for col, (name, (height, speed, cws)) in enumerate(zip(("before clean-up", "after clean-up"),
                                                           rows)):
        for row, values in enumerate((height, speed)):
            ax = axes[row, col]
            for k in range(4):
                ax.plot(times, values[:, k], color="0.8", lw=0.7, zorder=1)
                ax.scatter(times, values[:, k], c=colours[:, k], s=16, lw=0,
                           marker=_MARKERS[k], zorder=2)
            ax.grid(alpha=0.25)
            ax.tick_params(labelsize=8)
        axes[0, col].set_title(name, fontsize=11)
        axes[0, col].axhline(0.0, color="0.2", ls="--", lw=1, zorder=0)
        axes[1, col].text(0.99, 0.96, f"contact-weighted speed {cws:.3f} m/s",
                          transform=axes[1, col].transAxes, ha="right", va="top", fontsize=8,
                          color="0.3")
        axes[1, col].set_xlabel(f"time (s)   \u00b7   {fps:g} fps", fontsize=9)
    axes[0, 0].set_ylabel("height above floor (m)", fontsize=9)
    axes[1, 0].set_ylabel("speed (m/s)", fontsize=9)
    legend = [Line2D([], [], ls="", marker="o", color=CONTACT_COLOUR, label="in contact"),
              Line2D([], [], ls="", marker="o", color=FREE_COLOUR, label="not in contact")]
    legend += [Line2D([], [], ls="", marker=m, color="0.35", label=lab)
               for m, lab in zip(_MARKERS, FOOT_LABELS)]
    fig.legend(handles=legend, loc="outside lower center", ncol=len(legend), frameon=False)
    return fig


def plot_clean_feet(joints_mm, contact_probs, out_path, *, cleaned_mm=None, fps=MODEL_FPS,
                    threshold=CONTACT_THRESHOLD, title="generated motion", dpi=130) -> Path:
    """Write :func:`clean_feet_figure` to ``out_path`` (.png, .svg or .pdf, by extension;
    a temporary file renamed into place). Returns the path."""
    out_path = Path(out_path)
    fmt = figure_format(out_path)
    fig = clean_feet_figure(joints_mm, contact_probs, cleaned_mm=cleaned_mm, fps=fps,
                            threshold=threshold, title=title)
    return _save_figure(fig, out_path, fmt, dpi)


# --------------------------------------------------------------------------- GLB

def parse_frames(spec, n_frames) -> np.ndarray:
    """Frame indices from ``None`` (frame 0), an int, ``"A"``, ``"A:B"``/``"A:B:S"``
    (Python slice rules, B exclusive, negatives from the end), a slice or a sequence.

    Returns (K,) int64 indices, each in [0, n_frames). ValueError when empty/out of range.
    """
    if spec is None:
        spec = 0
    if isinstance(spec, str):
        parts = spec.split(":")
        try:
            nums = [int(p) if p.strip() else None for p in parts]
        except ValueError:
            raise ValueError(f"frames {spec!r}: expected A, A:B or A:B:S with integers") from None
        if len(parts) == 1:
            spec = nums[0]
        elif len(parts) <= 3:
            spec = slice(*nums)
        else:
            raise ValueError(f"frames {spec!r}: expected A, A:B or A:B:S")
    if isinstance(spec, slice):
        idx = np.arange(n_frames)[spec]
    else:
        idx = np.atleast_1d(np.asarray(spec, dtype=np.int64))
        idx = np.where(idx < 0, idx + n_frames, idx)
    if idx.size == 0:
        raise ValueError(f"frames {spec!r} select no frame of a {n_frames}-frame motion")
    if idx.min() < 0 or idx.max() >= n_frames:
        raise ValueError(f"frames {spec!r} out of range for a {n_frames}-frame motion")
    return idx.astype(np.int64)


MAX_GLB_FRAMES = 200


def export_glb(joints_mm, contacts, out_path, frames=None, *, bone_radius=0.015,
               foot_radius=0.035, spread=0.0) -> Path:
    """Write frames of a motion as a GLB scene (skeleton, floor, contact-coloured feet).

    ``joints_mm`` (T, 21, 3) MMM millimetres, y up; ``contacts`` (T, 4) in FOOT_JOINTS order,
    bool/uint8 labels or probabilities (>= 0.5 is contact), or None (all not in contact).
    ``frames``: see :func:`parse_frames` (default frame 0; at most 200 frames). The scene is
    in metres, y up (glTF's convention): bones are grey cylinders (darker for later frames
    of a strip), foot joints spheres red in contact / blue not, and a floor quad at the
    lowest foot joint of the whole motion (as in :func:`foot_heights_from_joints`).
    ``spread`` metres shifts each successive frame along x so a strip of frames standing
    in place does not overlap (0: frames where the motion puts them).
    Needs trimesh (``pip install 'contactprep[glb]'``).
    """
    try:
        import trimesh
    except ImportError:
        raise ImportError("GLB export needs trimesh, which is not installed: "
                          "pip install 'contactprep[glb]'") from None

    out_path = Path(out_path)
    if out_path.suffix.lower() != ".glb":
        raise ValueError(f"{out_path}: a GLB file must end in .glb")
    heights, floor = foot_heights_from_joints(joints_mm)
    j = np.asarray(joints_mm, dtype=np.float64) / MMM_UNITS_PER_METRE
    n_frames = len(j)
    if contacts is None:
        c = np.zeros((n_frames, 4), dtype=bool)
    else:
        c = np.asarray(contacts)
        if c.shape != (n_frames, 4):
            raise ValueError(f"contacts have shape {c.shape}, expected ({n_frames}, 4)")
        c = c >= CONTACT_THRESHOLD if c.dtype.kind == "f" else c.astype(bool)
    idx = parse_frames(frames, n_frames)
    if len(idx) > MAX_GLB_FRAMES:
        raise ValueError(f"{len(idx)} frames selected; a GLB strip takes at most "
                         f"{MAX_GLB_FRAMES} (use a step, e.g. A:B:10)")

    def coloured(mesh, rgba):
        mat = trimesh.visual.material.PBRMaterial(
            baseColorFactor=list(rgba), metallicFactor=0.0, roughnessFactor=0.8)
        mesh.visual = trimesh.visual.TextureVisuals(material=mat)
        return mesh

    scene = trimesh.Scene()
    red, blue = _rgba(CONTACT_COLOUR), _rgba(FREE_COLOUR)
    points = []
    for n, t in enumerate(idx):
        p = j[t] + np.array([spread * n, 0.0, 0.0])
        points.append(p)
        bones = [trimesh.creation.cylinder(radius=bone_radius, segment=p[[a, b]], sections=10)
                 for a, b in MMM_BONES if np.linalg.norm(p[a] - p[b]) > 1e-6]
        bones.append(trimesh.creation.icosphere(subdivisions=1, radius=bone_radius * 2.2)
                     .apply_translation(p[4]))  # the head end, so the skeleton reads upright
        shade = 170 - int(110 * n / max(len(idx) - 1, 1))
        scene.add_geometry(coloured(trimesh.util.concatenate(bones), (shade, shade, shade, 255)),
                           geom_name=f"frame{t:05d}_bones")
        for state, rgba in ((True, red), (False, blue)):
            feet = [trimesh.creation.icosphere(subdivisions=2, radius=foot_radius)
                    .apply_translation(p[FOOT_MMM_INDICES[k]])
                    for k in range(4) if c[t, k] == state]
            if feet:
                name = "contact" if state else "free"
                scene.add_geometry(coloured(trimesh.util.concatenate(feet), rgba),
                                   geom_name=f"frame{t:05d}_feet_{name}")
    pts = np.concatenate(points)
    lo, hi = pts.min(axis=0) - 0.5, pts.max(axis=0) + 0.5
    floor_v = np.array([[lo[0], floor, lo[2]], [hi[0], floor, lo[2]],
                        [hi[0], floor, hi[2]], [lo[0], floor, hi[2]]])
    # Both windings, so the floor shows from above and below in viewers that cull faces.
    floor_f = np.array([[0, 2, 1], [0, 3, 2], [0, 1, 2], [0, 2, 3]])
    scene.add_geometry(coloured(trimesh.Trimesh(floor_v, floor_f, process=False),
                                (205, 205, 200, 255)), geom_name="floor")

    blob = scene.export(file_type="glb")
    return _write_atomic(out_path, lambda fh: fh.write(blob))


def _rgba(hex_colour):
    h = hex_colour.lstrip("#")
    return tuple(int(h[i:i + 2], 16) for i in (0, 2, 4)) + (255,)


__all__ = [
    "contact_plot_data", "motion_plot_data", "foot_heights_from_joints", "load_motion_npy",
    "pick_ids", "plot_contacts", "figure_format", "parse_frames", "export_glb",
    "clean_feet_figure", "plot_clean_feet",
]
