"""Where a bag is: run directory / bag directory / storage file -> :class:`BagRef`, and the
run metadata (``custom_data['free_bench']``, or a killed recorder's ``run.yaml``).  No rclpy."""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from .data import BagError


@dataclass
class BagRef:
    path: Path                  # bag directory (or the file's directory)
    storage: str                # 'mcap' | 'sqlite3'
    files: list                 # storage files, in order
    metadata: dict | None       # rosbag2_bagfile_information or None
    warnings: list


def find_bag(path) -> Path:
    """A run directory -> its ``bag/``; a bag dir or storage file -> itself."""
    p = Path(path).expanduser()
    if not p.exists():
        raise BagError(f'{p}: no such file or directory')
    if p.is_dir() and (p / 'bag').is_dir():
        return p / 'bag'
    return p


def resolve_bag(path) -> BagRef:
    p = find_bag(path)
    warns: list[str] = []
    if p.is_file():
        suffix = p.suffix.lower()
        if suffix == '.mcap':
            return BagRef(p.parent, 'mcap', [p], None, warns)
        if suffix == '.db3':
            return BagRef(p.parent, 'sqlite3', [p], None, warns)
        if p.name == 'metadata.yaml':
            return resolve_bag(p.parent)
        raise BagError(f'{p}: not a bag (expected a bag directory, a .mcap or a .db3 file)')
    meta = None
    mpath = p / 'metadata.yaml'
    if mpath.is_file():
        try:
            import yaml
            doc = yaml.load(mpath.read_text(encoding='utf-8'),
                            Loader=getattr(yaml, 'CSafeLoader', yaml.SafeLoader)) or {}
            meta = doc.get('rosbag2_bagfile_information') if isinstance(doc, dict) else None
            if not isinstance(meta, dict):
                warns.append(f'{mpath}: no rosbag2_bagfile_information; scanning the storage files')
                meta = None
        except Exception as exc:  # noqa: BLE001 - any YAML problem: scan the files instead
            warns.append(f'{mpath} unreadable ({exc.__class__.__name__}); scanning the storage files')
            meta = None
    files: list[Path] = []
    storage = ''
    if meta is not None:
        storage = str(meta.get('storage_identifier', '') or '')
        for rel in meta.get('relative_file_paths', []) or []:
            f = p / Path(str(rel)).name
            if f.exists():
                files.append(f)
            elif f.with_suffix(f.suffix + '.zstd').exists():
                files.append(f.with_suffix(f.suffix + '.zstd'))
            else:
                warns.append(f'storage file {f.name} listed in metadata.yaml is missing')
    if not files:
        mc = sorted(p.glob('*.mcap')) + sorted(p.glob('*.mcap.zstd'))
        db = sorted(p.glob('*.db3')) + sorted(p.glob('*.db3.zstd'))
        if mc and not db:
            files, storage = mc, 'mcap'
        elif db and not mc:
            files, storage = db, 'sqlite3'
        elif mc and db:
            raise BagError(f'{p}: both .mcap and .db3 files and no usable metadata.yaml; pass one file')
        else:
            raise BagError(f'{p}: no bag here (no metadata.yaml, .mcap or .db3 file)')
        if meta is None:
            warns.append(f'{p}: metadata.yaml missing -- the recorder did not close the bag '
                         f'(killed?); run `./free recover {p}` to repair it')
    if storage not in ('mcap', 'sqlite3'):
        storage = 'mcap' if files[0].name.endswith(('.mcap', '.mcap.zstd')) else 'sqlite3'
    return BagRef(p, storage, files, meta, warns)


def custom_from_metadata(meta: dict | None) -> dict:
    if not meta:
        return {}
    cd = meta.get('custom_data') or {}
    return dict(cd) if isinstance(cd, dict) else {}


def parse_run_meta(custom: dict) -> dict:
    raw = custom.get('free_bench')
    if raw is None:
        return {}
    if isinstance(raw, dict):
        return raw
    try:
        v = json.loads(raw)
        return v if isinstance(v, dict) else {'value': v}
    except (TypeError, ValueError):
        return {}


def custom_from_run_dir(bag_path: Path) -> dict:
    """Killed recorder: the run directory's run.yaml still has the run metadata."""
    for cand in (bag_path.parent / 'run.yaml', bag_path / 'run.yaml'):
        if cand.is_file():
            try:
                import yaml
                doc = yaml.safe_load(cand.read_text()) or {}
                meta = doc.get('metadata')
                if isinstance(meta, dict):
                    return {'free_bench': json.dumps(meta, default=str)}
            except Exception:  # noqa: BLE001
                return {}
    return {}
