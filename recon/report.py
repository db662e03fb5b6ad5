"""HTML reports that open from the file system: one self-contained `index.html` per run, no server, no network.

The page embeds its pictures (base64 PNG) and its meshes (a base64 GLB in `write_glb`'s layout), and draws the
meshes with three.js (WebGL, with a depth buffer): drag to turn, right-drag to pan, wheel to zoom, double-click to
reset, a legend with a box per mesh and per group. three.js (with OrbitControls and GLTFLoader) is vendored in
`recon/assets/three-viewer.min.js` (version, build command and licence in `recon/assets/README.md`) and inlined
once per page that has a 3D view; where WebGL is missing the view says so. `write_recon_report` builds the page of
a `dreamgrasp reconstruct` folder; the evaluation reports (`agents.report`) use the same parts. `scene.glb` beside
the page holds the same meshes for other viewers.
"""

from __future__ import annotations

import base64
import functools
import html
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from recon.files import atomic_write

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


def viewer_meshes(meshes: list[ViewerMesh], max_faces: int = VIEWER_FACES) -> list[ViewerMesh]:
    """`meshes` within a 3D view's face budget: each simplified to its share of `max_faces` (at least 200)."""
    total = sum(len(m.mesh.faces) for m in meshes) or 1
    out = []
    for m in meshes:
        share = max(200, int(max_faces * len(m.mesh.faces) / total))
        out.append(ViewerMesh(m.name, simplify(m.mesh, share), m.colour, m.group, m.visible))
    return out


def viewer_data(meshes: list[ViewerMesh], max_faces: int = VIEWER_FACES) -> dict[str, Any]:
    """The meshes of a 3D view as JSON (per mesh flat vertex lists in mm-rounded metres, flat face lists), within
    the face budget; the page itself carries them as a GLB (`glb_bytes`), this is for scripts that want JSON."""
    return {
        "meshes": [
            {
                "name": m.name,
                "group": m.group,
                "rgb": list(m.colour),
                "on": m.visible,
                "v": np.round(np.asarray(m.mesh.vertices, dtype=float), 4).ravel().tolist(),
                "f": np.asarray(m.mesh.faces, dtype=int).ravel().tolist(),
            }
            for m in viewer_meshes(meshes, max_faces)
        ]
    }


THREE_BUNDLE = "three-viewer.min.js"  # recon/assets: three.js + OrbitControls + GLTFLoader, see its README.md
NO_WEBGL = "3D view needs WebGL"  # the fallback message, followed by "; the meshes are in <file>" when named


@functools.cache
def three_bundle() -> str:
    """The vendored three.js bundle (a classic script that sets `window.DGThree = {THREE, OrbitControls,
    GLTFLoader}`), read from the package data."""
    from importlib.resources import files

    return files("recon").joinpath("assets", THREE_BUNDLE).read_text(encoding="utf-8")


VIEWER_JS = (
    r"""
function dgViewer(id, glb, file) {
  const box = document.getElementById(id), legend = document.getElementById(id + '-legend');
  const W = box.clientWidth, H = box.clientHeight, T = window.DGThree;
  function fallback(why) {
    box.replaceChildren(); box.classList.add('nogl');
    const p = document.createElement('p'); box.appendChild(p);
    p.textContent = '"""
    + NO_WEBGL
    + r"""' + (file ? '; the meshes are in ' + file : '');
    if (why) console.warn('dgViewer ' + id + ': ' + why);
  }
  if (!T || !window.WebGLRenderingContext) return fallback(T ? 'no WebGLRenderingContext' : 'no three.js bundle');
  const THREE = T.THREE;
  let renderer;
  try {
    renderer = new THREE.WebGLRenderer({antialias: true, preserveDrawingBuffer: true});
  } catch (e) { return fallback(String(e)); }
  renderer.setPixelRatio(window.devicePixelRatio || 1); renderer.setSize(W, H);
  renderer.setClearColor(new THREE.Color('"""
    + VIEWER_BACKGROUND
    + r"""'), 1);
  box.appendChild(renderer.domElement);
  renderer.domElement.addEventListener('webglcontextlost', () => fallback('WebGL context lost'));  // e.g. > 16 views
  const scene = new THREE.Scene(), camera = new THREE.PerspectiveCamera(35, W / H, 1e-3, 100);
  camera.up.set(0, 0, 1);  // the world is z-up (glTF's y-up is not applied: the GLB holds world coordinates)
  scene.add(camera, new THREE.HemisphereLight(0xffffff, 0x444444, 1.6));
  const sun = new THREE.DirectionalLight(0xffffff, 1.6); sun.position.set(-0.4, 0.6, 1); camera.add(sun);
  const controls = new T.OrbitControls(camera, renderer.domElement);
  const draw = () => renderer.render(scene, camera);
  controls.addEventListener('change', draw);
  renderer.domElement.addEventListener('dblclick', () => { controls.reset(); draw(); });
  const raw = Uint8Array.from(atob(glb), c => c.charCodeAt(0)).buffer;
  new T.GLTFLoader().parse(raw, '', gltf => {
    const json = gltf.parser.json, meshes = [];
    gltf.scene.traverse(o => {
      if (!o.isMesh) return;
      const a = gltf.parser.associations.get(o) || {};
      const key = a.meshes !== undefined ? json.meshes[a.meshes].name
        : a.nodes !== undefined ? json.nodes[a.nodes].name : o.name;
      const parts = String(key || '').split('|');  // write_glb's "group|name|visible|r,g,b"
      const [group, name, on, rgb] = parts.length === 4 ? parts : ['', String(key), '1', '200,200,200'];
      const c = rgb.split(',').map(q => parseInt(q, 10) || 0);
      o.material = new THREE.MeshLambertMaterial({side: THREE.DoubleSide, flatShading: true,
        color: new THREE.Color().setRGB(c[0] / 255, c[1] / 255, c[2] / 255, THREE.SRGBColorSpace)});
      o.visible = on === '1';
      meshes.push({group, name, rgb: c, obj: o});
    });
    scene.add(gltf.scene);
    const bounds = new THREE.Box3();  // framed on what shows at first (everything when nothing does)
    for (const m of meshes) if (m.obj.visible) bounds.expandByObject(m.obj);
    if (bounds.isEmpty()) bounds.setFromObject(gltf.scene);
    const mid = bounds.getCenter(new THREE.Vector3());
    const r = Math.max(1e-3, 0.5 * bounds.getSize(new THREE.Vector3()).length());
    const yaw = Math.PI / 2 + 0.5, pitch = 0.45;  // from the front (robot side, -x), a little above
    const dist = r / Math.sin(THREE.MathUtils.degToRad(camera.fov / 2));  // the bounding sphere fits
    camera.position.set(mid.x - dist * Math.cos(pitch) * Math.sin(yaw), mid.y - dist * Math.cos(pitch) * Math.cos(yaw),
                        mid.z + dist * Math.sin(pitch));
    camera.near = dist / 100; camera.far = dist * 10; camera.updateProjectionMatrix();
    controls.target.copy(mid); controls.update(); controls.saveState();
    if (legend) buildLegend(meshes);
    draw();
  }, e => fallback('the GLB did not load: ' + e));
  function buildLegend(meshes) {
    const groups = new Map();
    for (const m of meshes) { if (!groups.has(m.group)) groups.set(m.group, []); groups.get(m.group).push(m); }
    for (const [group, members] of groups) {
      const boxes = [];
      let head = null;
      if (group) {
        const lab = document.createElement('label'), b = document.createElement('b'); lab.className = 'head';
        head = document.createElement('input'); head.type = 'checkbox'; head.className = 'group';
        lab.append(head, b); b.textContent = ' ' + group; legend.appendChild(lab);
      }
      const sync = () => {
        if (!head) return;
        const on = members.filter(m => m.obj.visible).length;
        head.checked = on === members.length; head.indeterminate = on > 0 && on < members.length;
      };
      for (const m of members) {
        const lab = document.createElement('label'), box = document.createElement('input');
        box.type = 'checkbox'; box.checked = m.obj.visible; boxes.push(box);
        box.onchange = () => { m.obj.visible = box.checked; sync(); draw(); };
        const sw = document.createElement('span'); sw.className = 'swatch';
        sw.style.background = 'rgb(' + m.rgb.join(',') + ')';
        lab.append(box, sw, document.createTextNode(' ' + m.name)); legend.appendChild(lab);
      }
      if (head) head.onchange = () => {
        members.forEach((m, i) => { m.obj.visible = head.checked; boxes[i].checked = head.checked; });
        sync(); draw();
      };
      sync();
    }
  }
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
.view3d { background: """
    + VIEWER_BACKGROUND
    + """; border-radius: 4px; overflow: hidden; cursor: grab; touch-action: none; flex: none; }
.view3d canvas { display: block; } .view3d.nogl { cursor: default; display: flex; align-items: center; }
.view3d.nogl p { color: #e8ecf2; margin: auto; padding: 12px; font-size: 14px; text-align: center; }
.legend { display: flex; flex-direction: column; gap: 3px; font-size: 13px; min-width: 160px; }
.legend label.head { margin-top: 6px; } .swatch { display: inline-block; width: 11px; height: 11px; margin-left: 4px; }
figure { margin: 6px 0 14px; } figure img { max-width: 100%; border: 1px solid #dde; }
figcaption { font-size: 12px; color: #555; } .note { font-size: 12px; color: #555; }
.replay { display: flex; gap: 16px; flex-wrap: wrap; align-items: flex-start; }
.replay figure { width: min-content; margin: 0 0 8px; } .replay figure img { max-width: none; }
h3 { font-size: 14px; margin: 16px 0 4px; }
"""
)


def esc(x: Any) -> str:
    return html.escape(str(x))


def viewer_html(
    element_id: str,
    meshes: list[ViewerMesh],
    width: int = 720,
    height: int = 440,
    caption: str = "",
    glb_file: str = "",
) -> str:
    """A 3D view (its box, legend, and the call that draws it); `page_html` adds the scripts it needs.

    The meshes travel as a base64 GLB in `write_glb`'s layout (simplified to the `VIEWER_FACES` budget), which the
    page's three.js reads with GLTFLoader; a legend row per mesh and a toggle per group. Without WebGL the box says
    so, and names `glb_file` where one is given (the run's file with the same meshes, e.g. "scene.glb")."""
    if not meshes:
        return f'<p class="note">No meshes to show{": " + esc(caption) if caption else ""}.</p>'
    glb = base64.b64encode(glb_bytes(viewer_meshes(meshes), colours=False)).decode()
    note = "drag to turn, right-drag to pan, wheel to zoom, double-click to reset; tick the legend to hide a mesh"
    return (
        f'<div class="viewer"><div class="view3d" id="{esc(element_id)}" style="width:{int(width)}px;'
        f'height:{int(height)}px"></div><div class="legend" id="{esc(element_id)}-legend"></div></div>'
        f'<p class="note">{esc(caption) + ". " if caption else ""}{note}.</p>'
        f'<script>dgViewer({json.dumps(element_id)}, "{glb}", {json.dumps(glb_file)});</script>'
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


def image_html(path: str | Path, caption: str = "", width: int | None = None) -> str:
    """A PNG or GIF embedded in the page (base64), with a caption, at `width` px if given (small camera images
    scaled up without smoothing); nothing if the file is missing."""
    path = Path(path)
    if not path.is_file():
        return ""
    data = base64.b64encode(path.read_bytes()).decode()
    mime = "image/gif" if path.suffix.lower() == ".gif" else "image/png"
    style = f' style="width:{int(width)}px;image-rendering:pixelated"' if width else ""
    return (
        f'<figure><img alt="{esc(path.name)}"{style} src="data:{mime};base64,{data}">'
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
    """A whole page: title, a line of metadata, the sections; three.js and the viewer script once, inlined, when a
    section has a 3D view."""
    scripts = f"<script>{three_bundle()}</script><script>{VIEWER_JS}</script>" if _has_viewer(sections) else ""
    return (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        f"<title>{esc(title)}</title><style>{CSS}</style>{scripts}</head><body>"
        f'<h1>{esc(title)}</h1><div class="meta">{meta}</div>{"".join(sections)}</body></html>\n'
    )


def _has_viewer(sections: list[str]) -> bool:
    return any("dgViewer(" in s for s in sections)


def glb_bytes(meshes: list[ViewerMesh], colours: bool = True) -> bytes:
    """The meshes as one glTF binary; each geometry named "group|name|visible|r,g,b" (what `load_meshes_glb` and the
    page's viewer read), coloured per face when `colours` (for other viewers; the page's viewer colours by name)."""
    scene, used = trimesh.Scene(), set()
    for m in meshes:
        mesh = trimesh.Trimesh(m.mesh.vertices, m.mesh.faces, process=False)
        if colours:
            mesh.visual = trimesh.visual.ColorVisuals(mesh, face_colors=[*m.colour, 255])
        rgb = ",".join(str(int(c)) for c in m.colour)
        name, k = m.name, 1
        while f"{m.group}|{name}|{rgb}" in used:  # trimesh would rename a repeated key, breaking the layout
            k += 1
            name = f"{m.name} ({k})"
        used.add(f"{m.group}|{name}|{rgb}")
        scene.add_geometry(mesh, geom_name=f"{m.group}|{name}|{int(m.visible)}|{rgb}")
    return scene.export(file_type="glb")


def write_glb(path: Path, meshes: list[ViewerMesh]) -> Path | None:
    """The meshes as one glTF binary (coloured per mesh), for other viewers; None when there are none."""
    if not meshes:
        return None
    return atomic_write(path, glb_bytes(meshes))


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
            glb_file="scene.glb",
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
    return atomic_write(folder / "index.html", page_html(f"Reconstruction {folder.name}", meta, sections))


def _files_list(folder: Path) -> str:
    names = ["gaussians.ply", "scene.glb", "scene.obj", "config.yaml", "summary.json", "views.png"]
    items = [f'<li><a href="{n}">{n}</a></li>' for n in names if (folder / n).exists()]
    if (folder / "instances").is_dir():
        items.append('<li><a href="instances/">instances/</a> (per instance: Gaussians PLY, mesh and hull OBJ)</li>')
    return f"<ul>{''.join(items)}</ul>"
