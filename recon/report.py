"""HTML reports that open from the file system: one self-contained `index.html` per run, no server, no network.

The page embeds its pictures (base64 PNG) and its meshes (JSON), and draws the meshes with a small Canvas-2D
viewer written here (drag to turn, wheel to zoom, double-click to reset, a legend to hide instances): no WebGL
and no JavaScript library, so it draws the same in any browser, headless ones included. `write_recon_report`
builds the page of a `dreamgrasp reconstruct` folder; the evaluation reports (`agents.report`) use the same
parts. `scene.glb` beside the page holds the same meshes for other viewers.
"""

from __future__ import annotations

import base64
import html
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

VIEWER_FACES = 30000  # faces per 3D view; larger meshes are simplified by vertex clustering
VIEWER_BACKGROUND = "#1e2430"  # the canvas colour (tests find the 3D area by it)
PALETTE = [
    (230, 25, 75),
    (60, 180, 75),
    (255, 225, 25),
    (0, 130, 200),
    (245, 130, 48),
    (145, 30, 180),
    (70, 240, 240),
    (240, 50, 230),
    (210, 245, 60),
    (250, 190, 212),
    (0, 128, 128),
    (170, 110, 40),
]  # = recon.figures.PALETTE: instance i has the colour of its masks


def instance_colour(instance_id: int) -> tuple[int, int, int]:
    """The colour of instance `instance_id` in the masks pictures (recon.figures.colourise)."""
    return PALETTE[(int(instance_id) - 1) % len(PALETTE)]


@dataclass
class ViewerMesh:
    """One mesh of a 3D view: a legend name, a colour and a group (a legend heading, e.g. prediction)."""

    name: str
    mesh: trimesh.Trimesh
    colour: tuple[int, int, int]
    group: str = ""
    visible: bool = True


def simplify(mesh: trimesh.Trimesh, max_faces: int) -> trimesh.Trimesh:
    """`mesh` with at most about `max_faces` faces: vertices merged on a grid grown until it fits."""
    if len(mesh.faces) <= max_faces:
        return mesh
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    cell = float(np.linalg.norm(np.ptp(v, axis=0))) / 200.0 or 1e-3
    for _ in range(30):
        keys = np.floor(v / cell).astype(np.int64)
        _, inverse = np.unique(keys, axis=0, return_inverse=True)
        inverse = inverse.ravel()
        faces = inverse[f]
        faces = faces[(faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])]
        if len(faces) <= max_faces:
            break
        cell *= 1.3
    points = np.zeros((inverse.max() + 1, 3))
    np.add.at(points, inverse, v)
    points /= np.bincount(inverse)[:, None]
    return trimesh.Trimesh(points, faces, process=False)


def viewer_data(meshes: list[ViewerMesh], max_faces: int = VIEWER_FACES) -> dict[str, Any]:
    """The JSON the viewer script draws: per mesh flat vertex (mm-rounded metres) and face lists."""
    total = sum(len(m.mesh.faces) for m in meshes) or 1
    out = []
    for m in meshes:
        share = max(200, int(max_faces * len(m.mesh.faces) / total))
        small = simplify(m.mesh, share)
        out.append(
            {
                "name": m.name,
                "group": m.group,
                "rgb": list(m.colour),
                "on": m.visible,
                "v": np.round(np.asarray(small.vertices, dtype=float), 4).ravel().tolist(),
                "f": np.asarray(small.faces, dtype=int).ravel().tolist(),
            }
        )
    return {"meshes": out}


VIEWER_JS = (
    r"""
function dgViewer(id, data) {
  const cv = document.getElementById(id), ctx = cv.getContext('2d');
  const legend = document.getElementById(id + '-legend');
  const meshes = data.meshes.map(m => ({...m, v: Float32Array.from(m.v), f: Uint32Array.from(m.f)}));
  const lo = [Infinity, Infinity, Infinity], hi = [-Infinity, -Infinity, -Infinity];
  for (const m of meshes) for (let i = 0; i < m.v.length; i++) {
    lo[i % 3] = Math.min(lo[i % 3], m.v[i]); hi[i % 3] = Math.max(hi[i % 3], m.v[i]);
  }
  const c = [0, 1, 2].map(k => (lo[k] + hi[k]) / 2);
  const r = Math.max(1e-3, 0.5 * Math.hypot(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]));
  for (const m of meshes) {  // face normals, world frame
    m.n = new Float32Array(m.f.length);
    for (let t = 0; t < m.f.length; t += 3) {
      const a = 3 * m.f[t], b = 3 * m.f[t + 1], d = 3 * m.f[t + 2];
      const ux = m.v[b] - m.v[a], uy = m.v[b + 1] - m.v[a + 1], uz = m.v[b + 2] - m.v[a + 2];
      const wx = m.v[d] - m.v[a], wy = m.v[d + 1] - m.v[a + 1], wz = m.v[d + 2] - m.v[a + 2];
      let nx = uy * wz - uz * wy, ny = uz * wx - ux * wz, nz = ux * wy - uy * wx;
      const l = Math.hypot(nx, ny, nz) || 1;
      m.n[t] = nx / l; m.n[t + 1] = ny / l; m.n[t + 2] = nz / l;
    }
  }
  const home = {yaw: Math.PI / 2 + 0.5, pitch: 0.45, zoom: 1.25};  // from the front (robot side), a little above
  let view = {...home}, pending = false;
  function draw() {
    pending = false;
    const W = cv.width, H = cv.height;
    ctx.fillStyle = '"""
    + VIEWER_BACKGROUND
    + r"""'; ctx.fillRect(0, 0, W, H);
    const cy = Math.cos(view.yaw), sy = Math.sin(view.yaw), cp = Math.cos(view.pitch), sp = Math.sin(view.pitch);
    const s = view.zoom * 0.45 * Math.min(W, H) / r, D = 4 * r;
    const tris = [];
    for (const m of meshes) {
      if (!m.on) continue;
      const n = m.v.length / 3, px = new Float32Array(n), py = new Float32Array(n), pz = new Float32Array(n);
      for (let i = 0; i < n; i++) {
        const x = m.v[3 * i] - c[0], y = m.v[3 * i + 1] - c[1], z = m.v[3 * i + 2] - c[2];
        const x1 = cy * x - sy * y, y1 = sy * x + cy * y;
        const depth = cp * y1 - sp * z, up = sp * y1 + cp * z, k = D / (D + depth);
        px[i] = W / 2 + x1 * s * k; py[i] = H / 2 - up * s * k; pz[i] = depth;
      }
      for (let t = 0; t < m.f.length; t += 3) {
        const a = m.f[t], b = m.f[t + 1], d = m.f[t + 2];
        const nx = m.n[t], ny = m.n[t + 1], nz = m.n[t + 2];
        const n1 = cy * nx - sy * ny, n2 = sy * nx + cy * ny;
        const nd = cp * n2 - sp * nz, nu = sp * n2 + cp * nz;
        const lit = 0.3 + 0.7 * Math.abs(0.35 * n1 + 0.45 * nu - 0.82 * nd);
        tris.push([pz[a] + pz[b] + pz[d], px[a], py[a], px[b], py[b], px[d], py[d],
                   'rgb(' + m.rgb.map(q => Math.round(q * lit)).join(',') + ')']);
      }
    }
    tris.sort((p, q) => q[0] - p[0]);  // far first
    ctx.lineWidth = 0.6;
    for (const t of tris) {
      ctx.beginPath(); ctx.moveTo(t[1], t[2]); ctx.lineTo(t[3], t[4]); ctx.lineTo(t[5], t[6]); ctx.closePath();
      ctx.fillStyle = t[7]; ctx.strokeStyle = t[7]; ctx.fill(); ctx.stroke();
    }
  }
  function later() { if (!pending) { pending = true; requestAnimationFrame(draw); } }
  let drag = null;
  cv.addEventListener('pointerdown', e => { drag = [e.clientX, e.clientY]; cv.setPointerCapture(e.pointerId); });
  cv.addEventListener('pointerup', () => { drag = null; });
  cv.addEventListener('pointermove', e => {
    if (!drag) return;
    view.yaw -= 0.01 * (e.clientX - drag[0]);
    view.pitch = Math.max(-1.5, Math.min(1.5, view.pitch + 0.01 * (e.clientY - drag[1])));
    drag = [e.clientX, e.clientY]; later();
  });
  cv.addEventListener('wheel', e => { e.preventDefault(); view.zoom *= Math.exp(-0.001 * e.deltaY); later(); },
                      {passive: false});
  cv.addEventListener('dblclick', () => { view = {...home}; later(); });
  if (legend) {
    let group = null;
    for (const m of meshes) {
      if (m.group && m.group !== group) {
        group = m.group; const h = document.createElement('b'); h.textContent = group; legend.appendChild(h);
      }
      const lab = document.createElement('label'), box = document.createElement('input');
      box.type = 'checkbox'; box.checked = m.on; box.onchange = () => { m.on = box.checked; later(); };
      const sw = document.createElement('span'); sw.className = 'swatch';
      sw.style.background = 'rgb(' + m.rgb.join(',') + ')';
      lab.append(box, sw, document.createTextNode(' ' + m.name)); legend.appendChild(lab);
    }
  }
  draw();
}
"""
)

CSS = (
    """
body { font-family: system-ui, sans-serif; margin: 16px 24px; color: #1b1f24; max-width: 1400px; }
h1 { font-size: 20px; margin: 0 0 4px; } h2 { font-size: 16px; margin: 22px 0 6px; }
.meta { color: #555; font-size: 13px; margin-bottom: 10px; }
table { border-collapse: collapse; font-size: 13px; margin: 4px 0 8px; }
th, td { border: 1px solid #ccd; padding: 3px 8px; text-align: right; }
th { background: #eef0f4; } td.l, th.l { text-align: left; }
tr.bad td { background: #fde8e8; }
.viewer { display: flex; gap: 12px; align-items: flex-start; }
.viewer canvas { background: """
    + VIEWER_BACKGROUND
    + """; border-radius: 4px; cursor: grab; touch-action: none; }
.legend { display: flex; flex-direction: column; gap: 3px; font-size: 13px; min-width: 160px; }
.legend b { margin-top: 6px; } .swatch { display: inline-block; width: 11px; height: 11px; margin-left: 4px; }
figure { margin: 6px 0 14px; } figure img { max-width: 100%; border: 1px solid #dde; }
figcaption { font-size: 12px; color: #555; } .note { font-size: 12px; color: #555; }
"""
)


def esc(x: Any) -> str:
    return html.escape(str(x))


def viewer_html(
    element_id: str, meshes: list[ViewerMesh], width: int = 720, height: int = 440, caption: str = ""
) -> str:
    """A 3D view (canvas, legend, the call that draws it); the page must include `VIEWER_JS` once."""
    if not meshes:
        return f'<p class="note">No meshes to show{": " + esc(caption) if caption else ""}.</p>'
    data = json.dumps(viewer_data(meshes), separators=(",", ":"))
    note = "drag to turn, wheel to zoom, double-click to reset; tick the legend to hide a mesh"
    return (
        f'<div class="viewer"><canvas id="{element_id}" width="{width}" height="{height}"></canvas>'
        f'<div class="legend" id="{element_id}-legend"></div></div>'
        f'<p class="note">{esc(caption) + ". " if caption else ""}{note}.</p>'
        f"<script>dgViewer({json.dumps(element_id)}, {data});</script>"
    )


def table_html(header: list[str], rows: list[list[Any]], left: int = 1, bad: list[bool] | None = None) -> str:
    """A table; the first `left` columns left-aligned, rows flagged in `bad` shaded."""
    cls = lambda j: ' class="l"' if j < left else ""  # noqa: E731
    head = "".join(f"<th{cls(j)}>{esc(h)}</th>" for j, h in enumerate(header))
    body = []
    for k, row in enumerate(rows):
        mark = ' class="bad"' if bad and bad[k] else ""
        body.append(f"<tr{mark}>" + "".join(f"<td{cls(j)}>{esc(_cell(x))}</td>" for j, x in enumerate(row)) + "</tr>")
    return f"<table><tr>{head}</tr>{''.join(body)}</table>"


def _cell(x: Any) -> str:
    if isinstance(x, float):
        if x != x:
            return "-"
        return f"{x:.2e}" if x and abs(x) < 0.01 else f"{x:.3f}"
    return "-" if x is None or x == "" else str(x)


def image_html(path: str | Path, caption: str = "") -> str:
    """A PNG embedded in the page (base64), with a caption; nothing if the file is missing."""
    path = Path(path)
    if not path.is_file():
        return ""
    data = base64.b64encode(path.read_bytes()).decode()
    return (
        f'<figure><img alt="{esc(path.name)}" src="data:image/png;base64,{data}">'
        f"<figcaption>{esc(caption or path.name)}</figcaption></figure>"
    )


def array_image_html(image: np.ndarray, caption: str = "") -> str:
    """An RGB uint8 array [H,W,3] embedded in the page as a PNG, with a caption."""
    import io

    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.asarray(image, dtype=np.uint8)).save(buf, format="PNG")
    data = base64.b64encode(buf.getvalue()).decode()
    return (
        f'<figure><img alt="{esc(caption)}" src="data:image/png;base64,{data}">'
        f"<figcaption>{esc(caption)}</figcaption></figure>"
    )


def masks_rgb(ids: np.ndarray) -> np.ndarray:
    """An instance-id image [H,W] in the instance colours (0 black), as recon.figures.colourise."""
    out = np.zeros((*ids.shape, 3), dtype=np.uint8)
    for i in np.unique(ids):
        if i > 0:
            out[ids == i] = instance_colour(int(i))
    return out


def page_html(title: str, meta: str, sections: list[str]) -> str:
    """A whole page: title, a line of metadata, the sections, the viewer script."""
    return (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        f"<title>{esc(title)}</title><style>{CSS}</style><script>{VIEWER_JS}</script></head><body>"
        f'<h1>{esc(title)}</h1><div class="meta">{meta}</div>{"".join(sections)}</body></html>\n'
    )


def write_text_atomic(path: Path, text: str) -> Path:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(path)
    return path


def write_glb(path: Path, meshes: list[ViewerMesh]) -> Path | None:
    """The meshes as one glTF binary (coloured per mesh), for other viewers; None when there are none."""
    if not meshes:
        return None
    scene = trimesh.Scene()
    for m in meshes:
        mesh = m.mesh.copy()
        mesh.visual = trimesh.visual.ColorVisuals(mesh, face_colors=[*m.colour, 255])
        rgb = ",".join(map(str, m.colour))
        scene.add_geometry(mesh, geom_name=f"{m.group}|{m.name}|{int(m.visible)}|{rgb}")
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(scene.export(file_type="glb"))
    tmp.replace(path)
    return path


TRUTH_COLOUR = (150, 156, 168)


def write_comparison_glb(
    path: Path, truth: dict[int, tuple[str, trimesh.Trimesh]], predicted: dict[int, trimesh.Trimesh]
) -> Path | None:
    """One scene's true meshes (grey, hidden at first in the viewer; id -> (label, mesh)) and predicted instance
    meshes (coloured by id) in one GLB, for a report's 3D view."""
    path.parent.mkdir(parents=True, exist_ok=True)
    meshes = [ViewerMesh(f"{i} {label}", m, TRUTH_COLOUR, "ground truth", False) for i, (label, m) in truth.items()]
    meshes += [ViewerMesh(f"{i}", m, instance_colour(i), "predicted") for i, m in predicted.items() if len(m.faces)]
    return write_glb(path, meshes)


def load_meshes_glb(path: Path) -> list[ViewerMesh]:
    """Read back what `write_glb` wrote (the geometry names hold "group|name|visible|r,g,b")."""
    scene = trimesh.load(path, force="scene")
    out = []
    for key, geom in scene.geometry.items():
        parts = str(key).split("|")
        group, name, visible, rgb = parts if len(parts) == 4 else ("", str(key), "1", "200,200,200")
        mesh = trimesh.Trimesh(geom.vertices, geom.faces, process=False)
        colour = tuple(int(c) for c in rgb.split(","))
        out.append(ViewerMesh(name, mesh, colour, group, visible == "1"))  # type: ignore[arg-type]
    return out


def recon_meshes(folder: Path) -> list[ViewerMesh]:
    """The instance meshes of a reconstruction folder (`instances/<id>_<label>.obj`), coloured by instance."""
    out = []
    for path in sorted((folder / "instances").glob("*.obj")):
        if path.stem.endswith("_hull"):
            continue
        ident, _, label = path.stem.partition("_")
        mesh = trimesh.load(path, force="mesh", process=False)
        if len(mesh.faces):
            out.append(ViewerMesh(f"{int(ident)} {label.replace('_', ' ')}", mesh, instance_colour(int(ident))))
    return out


GAUSSIANS_NOTE = (
    "gaussians.ply is a 3D Gaussian splatting PLY with the standard attribute names (x y z, nx ny nz, f_dc_0-2, "
    "opacity, scale_0-2 as log-scales, rot_0-3 as a wxyz quaternion; SH degree 0, so no f_rest_*), plus feat_i (the "
    "instance features), which viewers ignore: drop it into a 3DGS viewer that reads properties by name, such as "
    "SuperSplat or the antimatter15 splat viewer."
)


def write_recon_report(folder: str | Path) -> Path:
    """`index.html` (and `scene.glb`) for a reconstruction folder that `ReconResult.save` wrote."""
    folder = Path(folder)
    summary = json.loads((folder / "summary.json").read_text())
    meshes = recon_meshes(folder)
    write_glb(folder / "scene.glb", meshes)
    config = summary.get("config", {})
    t = summary.get("timings_s", {})
    meta = (
        f"preset <b>{esc(config.get('name', '?'))}</b>, seed {esc(summary.get('seed'))}, guidance "
        f"{esc(summary.get('guidance'))} / {esc(summary.get('instance_guidance'))}, rasterizer "
        f"{esc(summary.get('backend'))} on {esc(summary.get('device'))}, {esc(summary.get('gaussians'))} "
        "Gaussians, "
        f"{t.get('total', float('nan')):.1f} s"
    )
    insts = summary.get("instances", [])
    rows, bad = [], []
    for i in insts:
        size = "-" if not i.get("bounds") else " x ".join(f"{100 * d:.1f}" for d in np.ptp(np.array(i["bounds"]), 0))
        vol = i.get("hull_volume_m3")
        state = "LOST" if i["lost"] else "carved hull" if i.get("from_prior") else "ok"
        rows.append(
            [
                i["id"],
                i["label"],
                state,
                i["gaussians"],
                i["mesh_vertices"],
                size,
                "-" if vol is None else f"{vol * 1e6:.1f}",
            ]
        )
        bad.append(state != "ok")
    failures = [[f"instance {i['id']}", i["label"], "lost: no mesh (no Gaussians left)"] for i in insts if i["lost"]]
    failures += [
        [f"instance {i['id']}", i["label"], "mesh: the carved two-view hull (the Gaussians lost it)"]
        for i in insts
        if i.get("from_prior")
    ]
    failures += [
        [f"view {v} mask {m}", "-", "unmatched (no 3D instance)"]
        for v, masks in enumerate(summary.get("unmatched_masks") or [])
        for m in masks
    ]
    history = summary.get("history") or []
    last = history[-1] if history and isinstance(history[-1], dict) else {}
    sections = [
        "<h2>Instance meshes</h2>",
        viewer_html(
            "recon3d",
            meshes,
            caption="TSDF meshes, one colour per instance (the colours of the masks "
            "below); scene.glb holds them for other viewers",
        ),
        "<h2>Views</h2>",
        image_html(
            folder / "views.png",
            "one row per input view: input RGB | rendered RGB | input masks | rendered "
            "instance masks (cropped to the objects)",
        ),
        "<h2>Instances</h2>",
        table_html(["id", "label", "state", "Gaussians", "mesh vertices", "size cm", "hull cm³"], rows, 3, bad),
        "<h2>Failures</h2>",
        table_html(["what", "label", "why"], failures, 3) if failures else '<p class="note">None.</p>',
        "<h2>Timings (s)</h2>",
        table_html(list(t), [[round(v, 2) if isinstance(v, float) else v for v in t.values()]], 0) if t else "",
    ]
    if last:
        sections += ["<h2>Last coarse iteration</h2>", table_html(list(last), [list(last.values())], 0)]
    sections += ["<h2>Files</h2>", _files_list(folder), f'<p class="note">{esc(GAUSSIANS_NOTE)}</p>']
    return write_text_atomic(folder / "index.html", page_html(f"Reconstruction {folder.name}", meta, sections))


def _files_list(folder: Path) -> str:
    names = ["gaussians.ply", "scene.glb", "scene.obj", "config.yaml", "summary.json", "views.png"]
    items = [f'<li><a href="{n}">{n}</a></li>' for n in names if (folder / n).exists()]
    if (folder / "instances").is_dir():
        items.append('<li><a href="instances/">instances/</a> (per instance: Gaussians PLY, mesh and hull OBJ)</li>')
    return f"<ul>{''.join(items)}</ul>"
