"""Scene directory writer: Sionna XML, binary PLY, JSON sidecars, published atomically."""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import os
import shutil
import socket
import tempfile
from collections.abc import Callable
from html import escape
from pathlib import Path

import numpy as np

from owrt.geometry.mesh import Mesh
from owrt.materials import THICKNESS_M

PLY_FACE = np.dtype([("count", "u1"), ("index", "<i4", (3,))])


def write_ply(path: Path, mesh: Mesh) -> None:
    """Binary little-endian PLY: float32 x, y, z and int32 triangle indices."""
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment written by owrt\n"
        f"element vertex {len(mesh.vertices)}\nproperty float x\nproperty float y\nproperty float z\n"
        f"element face {len(mesh.faces)}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    faces = np.empty(len(mesh.faces), dtype=PLY_FACE)
    faces["count"] = 3
    faces["index"] = mesh.faces
    with open(path, "wb") as handle:
        handle.write(header.encode("ascii"))
        handle.write(np.ascontiguousarray(mesh.vertices, dtype="<f4").tobytes())
        handle.write(faces.tobytes())


def read_ply(path: Path) -> Mesh:
    """Read a PLY written by :func:`write_ply`."""
    data = Path(path).read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    counts = {}
    for line in data[:end].decode("ascii").splitlines():
        if line.startswith("element"):
            _, name, value = line.split()
            counts[name] = int(value)
    vertex_bytes = counts["vertex"] * 12
    vertices = np.frombuffer(data, dtype="<f4", count=counts["vertex"] * 3, offset=end).reshape(-1, 3)
    faces = np.frombuffer(data, dtype=PLY_FACE, count=counts["face"], offset=end + vertex_bytes)
    return Mesh(vertices.astype(float), faces["index"].astype(np.int64))


def scene_xml(objects: dict[str, dict]) -> str:
    """Mitsuba/Sionna scene XML; ``objects`` maps object name -> {"file", "material"}."""
    materials = sorted({o["material"] for o in objects.values()})
    lines = ['<scene version="2.1.0">']
    for name in materials:
        lines.append(f'    <bsdf type="itu-radio-material" id="{escape(name)}">')
        lines.append(f'        <string name="type" value="{escape(name.removeprefix("itu_"))}"/>')
        lines.append(f'        <float name="thickness" value="{THICKNESS_M}"/>')
        lines.append("    </bsdf>")
    for name, obj in objects.items():
        lines.append(f'    <shape type="ply" id="{escape("mesh-" + name)}">')
        lines.append(f'        <string name="filename" value="{escape(obj["file"])}"/>')
        lines.append('        <boolean name="face_normals" value="true"/>')
        lines.append(f'        <ref id="{escape(obj["material"])}" name="bsdf"/>')
        lines.append("    </shape>")
    lines.append("</scene>")
    return "\n".join(lines) + "\n"


def write_json(path: Path, data, indent: int | None = 2) -> None:
    """Sorted-key UTF-8 JSON; ``indent=None`` writes it compactly (json's C encoder: for large files)."""
    separators = None if indent else (",", ":")
    text = json.dumps(data, indent=indent, sort_keys=True, ensure_ascii=False, separators=separators)
    path.write_text(text + "\n", encoding="utf-8")


def replace_atomically(path: Path, write: Callable[[Path], object]) -> Path:
    """Call ``write(temporary)`` beside ``path``, then rename it onto ``path``: never half a file."""
    path = Path(path)
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f"{TEMPORARY}{owner_tag()}-", suffix=path.suffix)
    os.close(handle)
    try:
        write(Path(temporary))
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise
    return path


TEMPORARY = ".tmp-"  # every temporary file and directory owrt writes: .tmp-<owner tag>-<random>


def _start_ticks(pid: int | str) -> str | None:
    """A process's start time (clock ticks after boot) in this pid namespace; None when there is none or a zombie."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (FileNotFoundError, ProcessLookupError):
        return None
    return None if fields[0] in ("Z", "X") else fields[19]


@functools.cache
def _host_and_namespace() -> str:
    """The host (its name and this boot: names repeat across machines) and the pid namespace."""
    boot = Path("/proc/sys/kernel/random/boot_id").read_text().strip()
    host = hashlib.sha256(f"{socket.gethostname()} {boot}".encode()).hexdigest()[:8]
    return f"{host}.{os.stat('/proc/self/ns/pid').st_ino}"


def owner_tag() -> str:
    """This process as the owner of a temporary: host, pid namespace, pid and start time."""
    return f"{_host_and_namespace()}.{os.getpid()}.{_start_ticks('self')}"


@contextlib.contextmanager
def staging_directory(root: Path):
    """A private directory under ``root`` that is removed unless published. What a killed process left
    behind stays (named by :func:`owner_tag`): cleaning up after others is the service workers' chore."""
    root.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(dir=root, prefix=f"{TEMPORARY}{owner_tag()}-"))
    try:
        yield staging
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def publish(staging: Path, final: Path) -> bool:
    """Rename ``staging`` (its files synced) to ``final``; False when another process published it first."""
    for path in sorted(staging.rglob("*"), reverse=True):
        if path.is_file():
            with open(path, "rb") as handle:
                os.fsync(handle.fileno())
    try:
        os.rename(staging, final)
    except OSError:
        if final.is_dir():
            return False
        raise
    return True
