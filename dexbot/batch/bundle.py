"""A hand folder as data: its files' bytes travel with the variants to the workers.

Workers on other machines do not see the driver's file system, so the driver packs the hand
folder (URDF, servo map, meshes: every regular file under it) once, Ray stores it in its object
store, and each worker writes it into a private temporary folder the first time it sees it
(keyed by its digest) and loads the hand from there. A hand whose servo map attaches other URDFs
by relative path (`attach:`, e.g. hardware/leap_wrist's ../leap_hand/leap_hand.urdf) travels
with the folders of those URDFs, laid out as beside each other on the driver's machine, so the
relative paths hold on the worker (an absolute attach path is read on the worker's own file
system).
"""

from __future__ import annotations

import atexit
import hashlib
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

from dexbot.errors import HandDescriptionError
from dexbot.robot.hand import SERVO_MAP_FILE, resolve_hand_dir
from dexbot.robot.servo_map import load_servo_map

MAX_BUNDLE_BYTES = 256 * 2**20
"""Largest hand folder shipped to the workers [bytes] (meshes included)."""


@dataclass(frozen=True)
class HandBundle:
    """The files of a hand folder.

    Attributes:
        name: the folder's name (the hand's name: `Hand.name` is the folder name).
        origin: the folder on the driver's machine (recorded in the plan files).
        files: relative POSIX path -> content.
        digest: SHA-256 over the paths and contents.
        hand_path: "" when `files` are the hand folder's own (written under `name/`); else
            the hand folder's relative POSIX path among them (attached URDFs' folders beside).
    """

    name: str
    origin: str
    files: tuple[tuple[str, bytes], ...]
    digest: str
    hand_path: str = ""

    @classmethod
    def pack(cls, hand: str | Path) -> HandBundle:
        """Pack a hand folder (a path, or a name under hardware/)."""
        folder = resolve_hand_dir(hand).resolve()
        folders = [folder, *_attached_folders(folder)]
        top = Path(os.path.commonpath(folders)) if len(folders) > 1 else folder
        files, total, seen = [], 0, set()
        for source in folders:
            for path in sorted(source.rglob("*")):
                rel = path.relative_to(top)
                if (not path.is_file() or rel in seen
                        or any(p.startswith(".") or p == "__pycache__"
                               for p in path.relative_to(source).parts)):
                    continue
                seen.add(rel)
                data = path.read_bytes()
                total += len(data)
                if total > MAX_BUNDLE_BYTES:
                    raise HandDescriptionError(
                        f"hand folder {folder}: expected at most {MAX_BUNDLE_BYTES // 2**20} MiB "
                        f"to send to the workers, found more (at {rel})")
                files.append((rel.as_posix(), data))
        files.sort()
        h = hashlib.sha256()
        for rel_name, data in files:
            h.update(f"{rel_name}:{len(data)}:".encode())
            h.update(data)
        hand_path = folder.relative_to(top).as_posix() if len(folders) > 1 else ""
        return cls(folder.name, str(folder), tuple(files), "sha256:" + h.hexdigest(), hand_path)

    def write(self, root: Path) -> Path:
        """Write the files under `root` and return the hand folder among them."""
        base = root if self.hand_path else root / self.name
        for rel, data in self.files:
            target = base / rel
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(data)
        return root / self.hand_path if self.hand_path else base


def _attached_folders(folder: Path) -> list[Path]:
    """The folders of the URDFs the hand's servo map attaches by relative path."""
    servo_map = load_servo_map(folder / SERVO_MAP_FILE)
    out = []
    for attachment in servo_map.attach:
        if Path(attachment.urdf).expanduser().is_absolute():
            continue
        parent = (folder / attachment.urdf).resolve().parent
        if parent != folder and parent not in out:
            out.append(parent)
    return out


class BundleCache:
    """Hand folders written from bundles in this process, one temporary folder per digest
    (removed when the process exits)."""

    def __init__(self) -> None:
        self._root: Path | None = None
        self._folders: dict[str, Path] = {}

    def folder(self, bundle: HandBundle) -> Path:
        if bundle.digest not in self._folders:
            if self._root is None:
                self._root = Path(tempfile.mkdtemp(prefix="dexbot-batch-hands-"))
                atexit.register(shutil.rmtree, self._root, True)
            sub = self._root / bundle.digest.removeprefix("sha256:")[:16]
            self._folders[bundle.digest] = bundle.write(sub)
        return self._folders[bundle.digest]
