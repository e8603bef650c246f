"""What the bridge's web server serves: the page, the robots' URDFs and meshes, and the cell description.

Every file comes from this repository or an installed package (no CDN: labs run offline). URDF meshes are
referenced as ``package://NAME/...``; the page's URDF loader maps ``NAME`` to ``/packages/NAME/``, and this
module maps that back to the package's directory: the nearest ancestor of the URDF file named ``NAME`` (the ROS
convention, which example-robot-data's install follows). Of a package, only the files the URDFs refer to (and the
textures those meshes name) are served: the package root of example-robot-data holds 420 MB of other robots.

Anyone who reaches the port may ask for anything, so what a request can make the bridge hold is bounded: a path
must be canonical (what a browser sends: no ``.``, ``..`` or empty segment, no hidden name, no backslash), else
it is a 404; the cache of unchanging files is keyed on the resolved file, never on the URL, and holds at most
``cache_bytes``.
"""

from __future__ import annotations

import json
import logging
import mimetypes
import re
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import unquote

from kinematics.handles import handle_frame
from kinematics.robots import urdf_joint_chain, urdf_path
from kinematics.rotations import matrix_to_quat_floats
from schemas.cell import load_cell_file

from .config import BridgeConfig
from .transform import Transform

log = logging.getLogger("input_bridge")

STATIC_DIR = Path(__file__).resolve().parent / "web" / "static"
PACKAGE_EXTENSIONS = {".dae", ".stl", ".obj", ".png", ".jpg", ".jpeg", ".tga", ".urdf"}
_PACKAGE_REF = re.compile(r"package://([A-Za-z0-9_.\-]+)/")
_PACKAGE_FILE = re.compile(r"package://([A-Za-z0-9_.\-]+)/([^\"'<>\s]+)")
# Images a COLLADA mesh names as its textures, relative to the mesh file.
_DAE_IMAGE = re.compile(r"<init_from>\s*([^<\s]+\.(?:png|jpe?g|tga))\s*</init_from>", re.IGNORECASE)
# Longer than any path the page asks for; a longer one is refused before it is looked at.
MAX_PATH_LENGTH = 1024
# The vendored modules and one cell's meshes are 3-10 MB; this bounds the cache whatever the package holds.
DEFAULT_CACHE_BYTES = 64 * 1024 * 1024
CONTENT_TYPES = {
    ".js": "text/javascript",
    ".mjs": "text/javascript",
    ".html": "text/html; charset=utf-8",
    ".css": "text/css",
    ".json": "application/json",
    ".urdf": "application/xml",
    ".dae": "model/vnd.collada+xml",
    ".stl": "model/stl",
    ".png": "image/png",
    ".svg": "image/svg+xml",
}


@dataclass(frozen=True)
class Resource:
    body: bytes
    content_type: str
    cacheable: bool  # vendored modules and meshes do not change while the bridge runs


def _placement_pose(placement) -> dict:
    t = Transform.from_placement(placement)
    return {"xyz": t.translation.tolist(), "quat_xyzw": t.quat_xyzw().tolist()}


def _mount_pose(placement) -> dict:
    """A robot on a mobile base as mounted on it: the placement's height, roll and pitch (the base joints give
    x, y and yaw; the page's js/base.js puts the two together)."""
    roll, pitch, _ = placement.rpy_deg
    return _placement_pose(type(placement)(xyz=(0.0, 0.0, placement.xyz[2]), rpy_deg=(roll, pitch, 0.0)))


def _package_roots(urdf: Path) -> dict[str, Path]:
    roots = {}
    for name in sorted(set(_PACKAGE_REF.findall(urdf.read_text()))):
        root = next((p for p in urdf.parents if p.name == name), None)
        if root is None:
            log.warning(
                "URDF %s refers to package %r, but no directory above it has that name: its meshes will "
                "not load in the page",
                urdf,
                name,
            )
        else:
            roots[name] = root
    return roots


def cell_description(
    config: BridgeConfig, pairing_required: bool
) -> tuple[dict[str, object], dict[str, Path], dict[str, Path]]:
    """The page's view of the cell, the URDF per robot kind, and the package roots the URDFs refer to.

    From the cell file and the URDFs alone: each arm's joints are the URDF's chain to its tool parent, as the
    cell model has them, without loading Pinocchio into the bridge."""
    cell = load_cell_file(config.cell)
    urdfs: dict[str, Path] = {kind: urdf_path(kind).resolve() for kind in sorted({r.kind for r in cell.robots})}
    texts = {kind: path.read_text() for kind, path in urdfs.items()}
    packages: dict[str, Path] = {}
    for path in urdfs.values():
        packages.update(_package_roots(path))
    robots = [
        {"name": r.name, "kind": r.kind, "base": _placement_pose(r.base), "urdf": f"/robots/{r.kind}.urdf"}
        | ({} if r.mobile_base is None else {"mobile_base": r.mobile_base.kind, "mount": _mount_pose(r.base)})
        for r in cell.robots
    ]
    radius = cell.payload.handle_radius
    arms = []
    for r in cell.robots:
        for a in r.arms:
            joint_names = urdf_joint_chain(texts[r.kind], a.tool_parent)
            rotation, xyz = handle_frame(a.handle_azimuth_deg, radius)
            handle = {"xyz": xyz.tolist(), "quat_xyzw": matrix_to_quat_floats(rotation)}
            arms.append(
                {
                    "name": a.name,
                    "robot": r.name,
                    "joint_names": joint_names,
                    "rest_q": [float(a.rest_q.get(j, 0.0)) for j in joint_names],
                    "handle_in_payload": handle,
                }
            )
    payload = {"diameter": cell.payload.diameter, "handle_offset": cell.payload.handle_offset}
    description = _description(config, pairing_required, cell.name, robots, arms, payload, list(packages))
    return description, urdfs, packages


def bare_description(config: BridgeConfig, pairing_required: bool) -> dict[str, object]:
    """The page's cell without robots, for a bridge run with home and workspace but no cell file."""
    payload = {"diameter": 0.3, "handle_offset": 0.05}  # the bundled cells' sphere, only for the picture
    return _description(config, pairing_required, config.cell, [], [], payload, [])


def _description(config, pairing_required, name, robots, arms, payload, packages) -> dict[str, object]:
    """What the page needs beyond the robots: the payload, the workspace and the bridge's own settings."""
    home = {"xyz": config.home.position.as_list(), "quat_xyzw": config.home.orientation.as_list()}
    return {
        "cell": name,
        "robots": robots,
        "arms": arms,
        "payload": {**payload, "home": home},
        "workspace": {"min": list(config.workspace.min), "max": list(config.workspace.max)},
        "operator": config.operator.model_dump(mode="json"),
        "grab_hand": config.grab_hand,
        "grab_above": config.grab_above,
        "release_below": config.release_below,
        "packages": {p: f"/packages/{p}" for p in packages},
        "pairing": pairing_required,
    }


def canonical_path(url_path: str) -> str | None:
    """The URL's path if it is canonical (what a browser sends), with %-escapes decoded; None otherwise."""
    path = url_path.split("?", 1)[0].split("#", 1)[0]
    if len(path) > MAX_PATH_LENGTH or not path.startswith("/"):
        return None
    try:
        path = unquote(path, errors="strict")
    except UnicodeDecodeError:
        return None
    if "\\" in path or "\x00" in path or "%" in path:  # no double escapes either
        return None
    if path != "/" and any(s == "" or s.startswith(".") for s in path[1:].split("/")):
        return None
    return path


def _inside(root: Path, rel: str) -> Path | None:
    """The file ``rel`` names under ``root`` (rel from a canonical path), or None when it is not a file there."""
    path = (root / rel).resolve()
    return path if path.is_file() and path.is_relative_to(root.resolve()) else None


def referenced_files(urdfs: dict[str, Path], packages: dict[str, Path]) -> frozenset[Path]:
    """The package files the URDFs name (meshes), and the textures those meshes name: all the page can need."""
    files: set[Path] = set()
    for urdf in urdfs.values():
        for name, rel in _PACKAGE_FILE.findall(urdf.read_text(errors="replace")):
            root = packages.get(name)
            file = _inside(root, rel) if root is not None else None
            if root is None or file is None or file.suffix.lower() not in PACKAGE_EXTENSIONS:
                continue
            files.add(file)
            if file.suffix.lower() == ".dae":
                for image in _DAE_IMAGE.findall(file.read_text(errors="replace")):
                    texture = (file.parent / image).resolve()
                    if texture.is_file() and texture.is_relative_to(root.resolve()):
                        files.add(texture)
    return frozenset(files)


class Site:
    """URL path -> Resource, or None for a 404. Vendored modules and meshes are read once and kept (a few MB, at
    most ``cache_bytes``, least recently used out first); the page's own files are read per request, so an edit
    shows on reload."""

    def __init__(
        self,
        description: dict,
        urdfs: dict[str, Path],
        packages: dict[str, Path],
        static_dir: Path = STATIC_DIR,
        cache_bytes: int = DEFAULT_CACHE_BYTES,
    ):
        self.description = description
        self.urdfs = urdfs
        self.packages = packages
        self.static_dir = static_dir.resolve()
        self.package_files = referenced_files(urdfs, packages)
        self.cache_bytes = cache_bytes
        self._cache: OrderedDict[Path, Resource] = OrderedDict()
        self._cached_bytes = 0
        self.refused = 0  # non-canonical paths

    @property
    def cached(self) -> tuple[int, int]:
        """(files, bytes) in the cache now."""
        return len(self._cache), self._cached_bytes

    def get(self, url_path: str) -> Resource | None:
        path = canonical_path(url_path)
        if path is None:
            self.refused += 1
            return None
        if path in ("/", "/index.html"):
            return self._file(self.static_dir / "index.html", cacheable=False)
        if path == "/api/cell.json":
            return Resource(json.dumps(self.description).encode(), CONTENT_TYPES[".json"], cacheable=False)
        if path.startswith("/static/"):
            file = _inside(self.static_dir, path[len("/static/") :])
            return self._file(file, cacheable=path.startswith("/static/vendor/")) if file else None
        match = re.fullmatch(r"/robots/([a-z0-9_]+)\.urdf", path)
        if match and match.group(1) in self.urdfs:
            return self._file(self.urdfs[match.group(1)], cacheable=True)
        match = re.fullmatch(r"/packages/([A-Za-z0-9_.\-]+)/(.+)", path)
        if match and match.group(1) in self.packages:
            file = _inside(self.packages[match.group(1)], match.group(2))
            if file is not None and file in self.package_files:
                return self._file(file, cacheable=True)
        return None

    def _file(self, path: Path, cacheable: bool) -> Resource | None:
        if cacheable:
            path = path.resolve()
            hit = self._cache.get(path)
            if hit is not None:
                self._cache.move_to_end(path)
                return hit
        if not path.is_file():
            return None
        ctype = (
            CONTENT_TYPES.get(path.suffix.lower()) or mimetypes.guess_type(path.name)[0] or "application/octet-stream"
        )
        resource = Resource(path.read_bytes(), ctype, cacheable)
        if cacheable and len(resource.body) <= self.cache_bytes:
            self._cache[path] = resource
            self._cached_bytes += len(resource.body)
            while self._cached_bytes > self.cache_bytes:
                _, old = self._cache.popitem(last=False)
                self._cached_bytes -= len(old.body)
        return resource
