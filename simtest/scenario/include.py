"""Whole meshes in a scene file: Mitsuba XML scenes and mesh files, one scene object per shape.

::

    [[include]]
    file = "sionna:etoile"     # a scene Sionna RT ships (``sionna.rt.scene.<name>``), or a path relative
                               # to the scene file: a Mitsuba .xml scene or a .ply/.obj/.stl/.off/.glb/.gltf
    prefix = "etoile."         # put before every shape's name (default: none)
    materials = { marble = "concrete" }  # the file's material (XML bsdf id or ITU type, or a mesh
                               # file's material name) -> ITU material with parameters at the carrier
    material = "concrete"      # for the shapes whose material is neither ITU nor in `materials`
    scattering_coefficient = 0.3   # default: the XML material's, else 0.3
    thickness_m = 0.1          # default: the XML material's, else 0.1
    position_m = [0, 0, 0]     # the include's transform: world = T(position_m, rpy_deg) * scale * file
    rpy_deg = [0, 0, 0]        #   (glTF is y-up: rpy_deg = [90, 0, 0] stands it on the z-up world)
    scale = 1.0
    crop_xy_m = [-60, -40, 60, 40]  # keep only shapes whose x-y box meets this world rectangle

Every shape becomes one object named ``prefix + shape name`` (the XML ``id`` less Mitsuba's
``mesh-`` prefix, or the node name of a mesh file; characters a name may not hold become
``_``), so the truth's object ids name buildings. An object's pose is the centre of its
world bounding box with no rotation; its mesh is the shape in the world less that centre.

What the XML reader takes: top-level ``<bsdf>`` (``itu-radio-material`` with ``type``,
``thickness``, ``scattering_coefficient``, ``color``; any other BSDF by its ``id`` and its
``reflectance``/``base_color``/``color``, ``twosided`` looked through) and ``<shape>`` of type
``ply``, ``obj``, ``rectangle`` or ``cube`` with a ``bsdf`` (by ``<ref>`` or inline) and a
``to_world`` transform of ``matrix``, ``translate``, ``rotate`` and ``scale``; emitters,
sensors and integrators are skipped. Anything else that would change the geometry
(``<include>``, ``<default>``, ``$`` parameters, other shape types) is refused, as are XML
files with a DTD (no entity expansion). Each mistake is one :class:`ScenarioError` line
naming the scene file, the include key, the included file and the shape.

Mesh files are read by trimesh (cached per file and modification time, so the world
builder reads what the loader checked once); the camera uses their own colours
(:attr:`ShapeSpec.color_rgb`) and textures (:func:`shape_mesh`).
"""

from __future__ import annotations

import functools
import importlib.util
import math
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from simtest.config import NAME_RE, Table
from simtest.errors import ScenarioError
from simtest.scenario import limits as L
from simtest.scenario.materials import itu_colors, itu_ranges_ghz, materials_at, read_material
from simtest.scenario.rig import _rpy, read_position

SIONNA_PREFIX = "sionna:"
MESH_SUFFIXES = (".ply", ".obj", ".stl", ".off", ".glb", ".gltf")
MAX_XML_BYTES = 64 << 20      # a Mitsuba scene file (munich.xml is 0.5 MB)
MAX_SHAPES = 10_000           # shapes of one include
MAX_TEXTURE_PX = 1024         # a mesh file's own texture is cut down to this side for the camera
DEFAULT_SCATTERING = 0.3
DEFAULT_THICKNESS_M = 0.1
_UNSAFE = re.compile(r"[^A-Za-z0-9_.-]")


@dataclass(frozen=True)
class ShapeSpec:
    """One included shape, ready to become a scene object.

    ``file`` + ``part`` name its triangles (``part`` is a node of a multi-mesh file, "" for the
    whole file); ``T_world_file`` [4, 4] (row-major, 16 floats) places them in the world;
    ``centre_m`` is the centre of their world bounding box.
    """

    name: str
    file: Path
    part: str
    T_world_file: tuple[float, ...]
    centre_m: tuple[float, float, float]
    material: str
    scattering_coefficient: float
    thickness_m: float
    color_rgb: tuple[float, float, float] | None   # linear RGB in [0, 1], the file's own colour


# -- files ------------------------------------------------------------------------------------
def sionna_scenes() -> dict[str, Path]:
    """Name -> XML path of every scene Sionna RT ships (found without importing it)."""
    spec = importlib.util.find_spec("sionna")
    out: dict[str, Path] = {}
    for base in (spec.submodule_search_locations or []) if spec else []:
        root = Path(base) / "rt" / "scenes"
        if root.is_dir():
            out.update({d.name: d / f"{d.name}.xml" for d in sorted(root.iterdir()) if (d / f"{d.name}.xml").is_file()})
    return out


def resolve_file(t: Table, base_dir: Path) -> Path:
    """The file of ``[[include]] file``: a Sionna scene name or a path relative to ``base_dir``."""
    rel = t.str("file")
    if rel.startswith(SIONNA_PREFIX):
        name = rel[len(SIONNA_PREFIX):]
        scenes = sionna_scenes()
        if name not in scenes:
            have = ", ".join(sorted(scenes)) or "none (is sionna installed?)"
            t.fail(f"Sionna RT ships no scene {name!r}; available: {have}", "file")
        return scenes[name]
    path = (base_dir / rel).resolve()
    if not path.is_file():
        t.fail(f"'{rel}' not found (looked in {path.parent}); fix the path, which is relative to the scene file",
               "file")
    if path.suffix.lower() not in (".xml", *MESH_SUFFIXES):
        t.fail(f"'{rel}' is neither a Mitsuba .xml scene nor a mesh file ({', '.join(MESH_SUFFIXES)})", "file")
    return path


@dataclass(frozen=True)
class _Part:
    mesh: object                  # trimesh.Trimesh in the file's coordinates (scene-graph transforms applied)
    material: str                 # the file's material name, "" if none
    color_rgb: tuple[float, float, float] | None
    image: np.ndarray | None      # uint8 [H, W, 3] texture (with mesh.visual.uv), or None


@functools.lru_cache(maxsize=MAX_SHAPES)
def _read_parts(path: str, mtime_ns: int, size: int) -> dict[str, _Part] | str:
    """Node name -> part of a mesh file, or the reason it cannot be read. Shared: copy before changing."""
    import trimesh

    try:
        if path.lower().endswith(".ply"):  # one mesh: trimesh's PLY parser alone, 4x faster than its loader
            from trimesh.exchange.ply import load_ply

            with open(path, "rb") as fh:
                kw = load_ply(fh, skip_materials=True)
            cols = {k: kw[k] for k in ("face_colors", "vertex_colors") if kw.get(k) is not None}
            faces = kw.get("faces")
            mesh = trimesh.Trimesh(vertices=kw["vertices"], faces=faces if faces is not None else np.zeros((0, 3), int),
                                   process=False, **cols)
            geoms = {Path(path).name: (np.eye(4), mesh)}
        else:
            scene = trimesh.load_scene(path)
            geoms = {}
            for node in scene.graph.nodes_geometry:
                T, gname = scene.graph[node]
                geoms[str(node)] = (T, scene.geometry[gname])
    except Exception as exc:  # trimesh raises many types for bad files
        return f"cannot read it ({type(exc).__name__}: {str(exc)[:200]})"
    parts: dict[str, _Part] = {}
    for node, (T, geom) in geoms.items():
        if not isinstance(geom, trimesh.Trimesh) or len(geom.faces) == 0:
            parts[node] = _Part(None, "", None, None)
            continue
        mesh = geom
        if not np.array_equal(T, np.eye(4)):
            mesh = geom.copy()
            mesh.apply_transform(T)
        parts[node] = _Part(mesh, *_visual(mesh))
    return parts


def _visual(mesh) -> tuple[str, tuple[float, float, float] | None, np.ndarray | None]:
    """(material name, colour, texture) of a trimesh mesh's visual."""
    vis = mesh.visual
    mat = getattr(vis, "material", None)
    if mat is not None:
        name = str(getattr(mat, "name", "") or "")
        img = getattr(mat, "baseColorTexture", None)
        if img is None:
            img = getattr(mat, "image", None)
        image = None
        if img is not None and getattr(vis, "uv", None) is not None and len(vis.uv) == len(mesh.vertices):
            img = img.convert("RGB")
            if max(img.size) > MAX_TEXTURE_PX:
                img.thumbnail((MAX_TEXTURE_PX, MAX_TEXTURE_PX))
            image = np.asarray(img, dtype=np.uint8)
        factor = getattr(mat, "baseColorFactor", None)
        if factor is None:
            factor = getattr(mat, "main_color", None)
        color = None if factor is None else tuple(float(c) / 255.0 for c in np.asarray(factor)[:3])
        return name, color, image
    if getattr(vis, "defined", False) and vis.kind in ("face", "vertex"):
        cols = vis.face_colors if vis.kind == "face" else vis.vertex_colors
        return "", tuple(float(c) / 255.0 for c in np.asarray(cols, dtype=float)[:, :3].mean(axis=0)), None
    return "", None, None


@functools.lru_cache(maxsize=MAX_SHAPES)
def _digest(path: str, mtime_ns: int, size: int) -> str:
    import hashlib

    with open(path, "rb") as fh:
        return hashlib.file_digest(fh, "sha256").hexdigest()


def file_digest(path: Path) -> str:
    """SHA-256 of a file (cached per modification time)."""
    st = Path(path).stat()
    return _digest(str(path), st.st_mtime_ns, st.st_size)


def _parts(path: Path) -> dict[str, _Part] | str:
    st = path.stat()
    return _read_parts(str(path), st.st_mtime_ns, st.st_size)


def shape_mesh(file: Path, part: str, T_world_file: tuple[float, ...]):
    """(world mesh, own texture or None) of an included shape.

    ``part``: a node of a mesh file, "" for the whole file, or ``<cube>`` / ``<rectangle>`` for a
    Mitsuba primitive. Raises ScenarioError when the file changed since the scene was loaded.
    """
    T = np.asarray(T_world_file, dtype=float).reshape(4, 4)
    if part in ("<cube>", "<rectangle>"):
        mesh = _primitive(part[1:-1])
        mesh.apply_transform(T)
        return mesh, None
    parts = _parts(Path(file))
    got = None
    if isinstance(parts, dict):
        got = _whole(parts) if not part else parts.get(part)
    if got is None or got.mesh is None:
        raise ScenarioError(f"{file}: shape '{part or Path(file).name}' is gone or has no faces (did the file "
                            "change after the scene was loaded?)")
    mesh = got.mesh.copy()
    mesh.apply_transform(T)
    return mesh, got.image


def _whole(parts: dict[str, _Part]) -> _Part | None:
    """All parts of a file as one (a Mitsuba shape is its whole file)."""
    import trimesh

    meshes = [p for p in parts.values() if p.mesh is not None]
    if not meshes:
        return None
    if len(meshes) == 1:
        return meshes[0]
    return _Part(trimesh.util.concatenate([p.mesh for p in meshes]), meshes[0].material, meshes[0].color_rgb, None)


# -- Mitsuba XML ------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Bsdf:
    key: str                      # the id, or the ITU type of an inline one
    itu_type: str                 # "" when not an ITU radio material
    thickness_m: float | None
    scattering: float | None
    color_rgb: tuple[float, float, float] | None


@dataclass(frozen=True)
class _XmlShape:
    name: str
    file: Path | None             # None for rectangle / cube
    kind: str
    bsdf: _Bsdf | None
    T_file: np.ndarray            # to_world [4, 4]


class _XmlError(Exception):
    pass


def _floats(text: str, n: int | None, what: str) -> list[float]:
    try:
        vals = [float(v) for v in re.split(r"[\s,]+", text.strip()) if v]
    except ValueError:
        raise _XmlError(f"{what}: {text[:40]!r} is not a list of numbers") from None
    if (n is not None and len(vals) != n) or not all(math.isfinite(v) for v in vals):
        raise _XmlError(f"{what}: expected {n} finite numbers, got {text[:40]!r}")
    return vals


def _xyz(el: ET.Element, default: float, what: str) -> np.ndarray:
    if "value" in el.attrib:
        v = _floats(el.attrib["value"], None, what)
        if len(v) == 1:
            return np.full(3, v[0])
        if len(v) != 3:
            raise _XmlError(f"{what}: expected 1 or 3 numbers")
        return np.asarray(v)
    return np.asarray([_floats(el.attrib.get(k, str(default)), 1, what)[0] for k in "xyz"])


def _transform(el: ET.Element, shape: str) -> np.ndarray:
    """The [4, 4] matrix of a Mitsuba ``<transform>``: each child applied after the previous ones."""
    T = np.eye(4)
    for op in el:
        what = f"shape '{shape}': <{op.tag}>"
        M = np.eye(4)
        if op.tag == "matrix":
            M = np.asarray(_floats(op.attrib.get("value", ""), 16, what)).reshape(4, 4)
        elif op.tag == "translate":
            M[:3, 3] = _xyz(op, 0.0, what)
        elif op.tag == "scale":
            M[:3, :3] = np.diag(_xyz(op, 1.0, what))
        elif op.tag == "rotate":
            from scipy.spatial.transform import Rotation

            axis = _xyz(op, 0.0, what)
            angle = _floats(op.attrib.get("angle", "0"), 1, what)[0]
            if np.linalg.norm(axis) == 0:
                raise _XmlError(f"{what}: the rotation axis is zero")
            M[:3, :3] = Rotation.from_rotvec(np.radians(angle) * axis / np.linalg.norm(axis)).as_matrix()
        else:
            raise _XmlError(f"{what} is not supported in a transform (use matrix, translate, rotate, scale)")
        T = M @ T
    if abs(np.linalg.det(T[:3, :3])) < 1e-12 or np.any(T[3] != (0, 0, 0, 1)):
        raise _XmlError(f"shape '{shape}': its to_world transform is singular or not affine")
    return T


def _props(el: ET.Element) -> dict[str, tuple[str, str]]:
    """name -> (tag, value) of the property children of an element."""
    return {c.attrib["name"]: (c.tag, c.attrib.get("value", "")) for c in el if "name" in c.attrib}


def _read_bsdf(el: ET.Element) -> _Bsdf:
    inner = el
    while inner.attrib.get("type") == "twosided" and inner.find("bsdf") is not None:
        inner = inner.find("bsdf")
    props = _props(inner)
    typ = inner.attrib.get("type", "")
    itu = props.get("type", ("", ""))[1] if typ == "itu-radio-material" else ""
    color = None
    for key in ("color", "reflectance", "base_color"):
        tag, value = props.get(key, ("", ""))
        if tag == "rgb":
            color = tuple(min(max(c, 0.0), 1.0) for c in _floats(value, 3, f"bsdf '{el.attrib.get('id', '')}' {key}"))
            break
    if color is None and itu:
        color = _itu_color(itu)

    def num(key: str) -> float | None:
        tag, value = props.get(key, ("", ""))
        return _floats(value, 1, f"bsdf '{el.attrib.get('id', '')}' {key}")[0] if tag == "float" else None

    return _Bsdf(el.attrib.get("id", itu), itu, num("thickness"), num("scattering_coefficient"), color)


def _itu_color(itu: str) -> tuple[float, float, float] | None:
    return itu_colors().get(itu)


def read_xml(path: Path) -> list[_XmlShape]:
    """The shapes of a Mitsuba XML scene; raises _XmlError with a one-line reason."""
    if path.stat().st_size > MAX_XML_BYTES:
        raise _XmlError(f"is larger than {MAX_XML_BYTES >> 20} MiB")
    raw = path.read_bytes()
    if b"<!DOCTYPE" in raw or b"<!ENTITY" in raw:
        raise _XmlError("has a DTD or entities, which a Mitsuba scene does not need; remove them")
    try:
        root = ET.fromstring(raw)
    except ET.ParseError as exc:
        raise _XmlError(f"is not valid XML ({exc})") from None
    if root.tag != "scene":
        raise _XmlError(f"is not a Mitsuba scene (root <{root.tag}>, expected <scene>)")
    bsdfs: dict[str, _Bsdf] = {}
    shapes: list[_XmlShape] = []
    for el in root.iter():
        for k, v in el.attrib.items():
            if "$" in v:
                raise _XmlError(f"<{el.tag} {k}={v[:40]!r}> uses a $parameter, which is not supported; "
                                "write the value")
    for el in root:
        if el.tag in ("include", "default"):
            raise _XmlError(f"<{el.tag}> is not supported; inline what it refers to")
        if el.tag == "bsdf":
            b = _read_bsdf(el)
            if b.key:
                bsdfs[b.key] = b
        elif el.tag == "shape":
            shapes.append(_read_xml_shape(el, path, bsdfs, len(shapes)))
            if len(shapes) > MAX_SHAPES:
                raise _XmlError(f"has more than {MAX_SHAPES} shapes")
    return shapes


def _read_xml_shape(el: ET.Element, path: Path, bsdfs: dict[str, _Bsdf], index: int) -> _XmlShape:
    kind = el.attrib.get("type", "")
    props = _props(el)
    fname = props.get("filename", ("", ""))[1]
    name = el.attrib.get("id", "") or (Path(fname).stem if fname else f"shape_{index}")
    name = name.removeprefix("mesh-")
    if kind not in ("ply", "obj", "rectangle", "cube"):
        raise _XmlError(f"shape '{name}' has type '{kind}', which is not supported (use ply, obj, rectangle, cube)")
    file = None
    if kind in ("ply", "obj"):
        if not fname:
            raise _XmlError(f"shape '{name}' has no filename")
        file = (path.parent / fname).resolve()
        if not file.is_file():
            raise _XmlError(f"shape '{name}': mesh file '{fname}' not found (looked in {file.parent})")
    bsdf = None
    for c in el:
        if c.tag == "ref" and c.attrib.get("name", "bsdf") == "bsdf":
            ref = c.attrib.get("id", "")
            if ref not in bsdfs:
                raise _XmlError(f"shape '{name}' refers to bsdf '{ref}', which the file does not define")
            bsdf = bsdfs[ref]
        elif c.tag == "bsdf":
            bsdf = _read_bsdf(c)
    T = np.eye(4)
    for c in el:
        if c.tag == "transform" and c.attrib.get("name") == "to_world":
            T = _transform(c, name)
    return _XmlShape(name, file, kind, bsdf, T)


def _primitive(kind: str):
    """Mitsuba's rectangle ([-1, 1]^2 at z = 0) and cube ([-1, 1]^3) as trimesh meshes."""
    import trimesh

    if kind == "cube":
        return trimesh.creation.box(extents=(2.0, 2.0, 2.0))
    v = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float)
    return trimesh.Trimesh(vertices=v, faces=[[0, 1, 2], [0, 2, 3]], process=False)


# -- the [[include]] table ---------------------------------------------------------------------
@dataclass(frozen=True)
class _Source:
    """A shape before material resolution: its triangles, the file's material and colour."""

    name: str
    file: Path
    part: str
    T_file: np.ndarray            # file coordinates -> include coordinates
    mesh: object                  # trimesh, file coordinates (for bounds); None for no faces
    material: str                 # the file's material key ("" if none)
    itu_type: str                 # the ITU type the file gives, "" if none
    thickness_m: float | None
    scattering: float | None
    color_rgb: tuple[float, float, float] | None


def _sources(t: Table, path: Path) -> list[_Source]:
    def fail(msg: str):
        t.fail(f"{path.name}: {msg}", "file")

    if path.suffix.lower() == ".xml":
        try:
            shapes = read_xml(path)
        except _XmlError as exc:
            fail(str(exc))
        except OSError as exc:
            fail(f"cannot read it ({exc.strerror or type(exc).__name__})")
        out = []
        for s in shapes:
            if s.file is None:
                mesh = _primitive(s.kind)
                part = None
            else:
                parts = _parts(s.file)
                if isinstance(parts, str):
                    fail(f"shape '{s.name}': mesh file '{s.file.name}' {parts}")
                part = _whole(parts)
                mesh = part.mesh if part is not None else None
            b = s.bsdf
            file, part_name = (s.file, "") if s.file is not None else (path, f"<{s.kind}>")
            out.append(_Source(s.name, file, part_name,
                               s.T_file, mesh, b.key if b else "", b.itu_type if b else "",
                               b.thickness_m if b else None, b.scattering if b else None,
                               (b.color_rgb if b else None) or (part.color_rgb if part is not None else None)))
        return out
    parts = _parts(path)
    if isinstance(parts, str):
        fail(parts)
    if not parts:
        fail("holds no mesh")
    single = len(parts) == 1
    return [_Source(path.stem if single else node, path, node, np.eye(4), p.mesh, p.material, "", None, None,
                    p.color_rgb) for node, p in parts.items()]


def _safe_name(prefix: str, name: str) -> str:
    body = _UNSAFE.sub("_", name).lstrip(".") or "shape"
    return (prefix + body)[:64]


def include_transform(t: Table) -> np.ndarray:
    """T_world_include [4, 4] from ``position_m``, ``rpy_deg`` and ``scale`` of an include table."""
    from simtest.frames import make_pose, rotation_from_rpy

    pos = read_position(t, default=[0.0, 0.0, 0.0])
    rpy = _rpy(t)
    scale = t.float("scale", 1.0, positive=True, max=L.MAX_MESH_SCALE)
    T = make_pose(rotation_from_rpy(*rpy), pos)
    T[:3, :3] *= scale
    return T


def read_include(t: Table, base_dir: Path, fc_hz: float) -> tuple[Path, list[ShapeSpec]]:
    """The included file and its shapes (cropped), with materials resolved at the carrier ``fc_hz``.

    Raises ScenarioError (one line naming the scene file, the key, the included file and the
    shape): a missing file, a mesh with no faces, a material that is neither ITU nor mapped, a
    material without ITU parameters at ``fc_hz``, a ``materials`` key the file does not use.
    """
    path = resolve_file(t, base_dir)
    prefix = t.str("prefix", "", max_len=40)
    if prefix and not NAME_RE.fullmatch(prefix + "x"):
        t.fail(f"{prefix!r} may hold only letters, digits, '_', '-' and '.' (not first)", "prefix")
    default_mat = read_material(t, "material", fc_hz, "") if t.has("material") else ""
    scattering = t.float("scattering_coefficient", min=0.0, max=1.0) if t.has("scattering_coefficient") else None
    thickness = (t.float("thickness_m", positive=True, max=L.MAX_THICKNESS_M, unit="m")
                 if t.has("thickness_m") else None)
    T_include = include_transform(t)
    crop = None
    if t.has("crop_xy_m"):
        crop = t.vec("crop_xy_m", 4, min=-L.MAX_COORD_M, max=L.MAX_COORD_M, unit="m")
        if not (crop[0] < crop[2] and crop[1] < crop[3]):
            t.fail(f"must be [x_min, y_min, x_max, y_max] with x_min < x_max and y_min < y_max, got {list(crop)}",
                   "crop_xy_m")
    mt = t.table("materials")
    mapping = {key: read_material(mt, key, fc_hz) for key in list(mt._data)}
    sources = _sources(t, path)
    known = {s.material for s in sources if s.material} | {s.itu_type for s in sources if s.itu_type}
    for key in mapping:
        if key not in known:
            mt.fail(f"{path.name} has no material {key!r}; its materials: {', '.join(sorted(known)) or 'none'}")
    mt.done()
    usable = materials_at(fc_hz)
    shapes: list[ShapeSpec] = []
    names: set[str] = set()
    for s in sources:
        if s.mesh is None or len(s.mesh.faces) == 0:
            t.fail(f"{path.name}: shape '{s.name}' has a mesh with no faces; remove the shape or fix its file",
                   "file")
        T = T_include @ s.T_file
        v = np.asarray(s.mesh.vertices, dtype=float) @ T[:3, :3].T + T[:3, 3]
        lo, hi = v.min(axis=0), v.max(axis=0)
        if crop is not None and (hi[0] < crop[0] or lo[0] > crop[2] or hi[1] < crop[1] or lo[1] > crop[3]):
            continue
        mat = mapping.get(s.material) or mapping.get(s.itu_type) or s.itu_type or default_mat
        if not mat:
            t.fail(f"{path.name}: shape '{s.name}' has material {s.material or 'none'!r}, which is not an ITU radio "
                   f"material; map it in [{t.path}.materials] or give [{t.path}] material", "materials")
        if mat not in usable:
            ranges = itu_ranges_ghz().get(mat)
            have = f"(only {', '.join(f'{a:g}-{b:g}' for a, b in ranges)} GHz)" if ranges else "(not an ITU material)"
            t.fail(f"{path.name}: shape '{s.name}': material '{mat}' has no ITU parameters at {fc_hz / 1e9:g} GHz "
                   f"{have}; map '{s.material or mat}' to one of {', '.join(usable)} in [{t.path}.materials]",
                   "materials")
        name = _safe_name(prefix, s.name)
        k = 2
        while name in names:
            name = _safe_name(prefix, f"{s.name}-{k}")
            k += 1
        names.add(name)
        shapes.append(ShapeSpec(
            name=name, file=s.file, part=s.part, T_world_file=tuple(float(x) for x in T.reshape(-1)),
            centre_m=tuple(float(c) for c in (lo + hi) / 2), material=mat,
            scattering_coefficient=scattering if scattering is not None else (
                s.scattering if s.scattering is not None else DEFAULT_SCATTERING),
            thickness_m=thickness if thickness is not None else (
                s.thickness_m if s.thickness_m is not None and s.thickness_m > 0 else DEFAULT_THICKNESS_M),
            color_rgb=s.color_rgb))
    if not shapes:
        t.fail(f"{path.name}: no shape lies inside crop_xy_m; widen the rectangle", "crop_xy_m")
    t.done()
    return path, shapes
