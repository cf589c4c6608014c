"""Where a bag is: run directory / bag directory / storage file -> :class:`BagRef`, and the
run metadata (``custom_data['free_bench']``, or a killed recorder's ``run.yaml``).  No rclpy."""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from free_analysis.bag.data import BagError


@dataclass
class BagRef:
    path: Path                  # bag directory (or the file's directory)
    storage: str                # 'mcap' | 'sqlite3'
    files: list                 # storage files, in order
    metadata: dict | None       # rosbag2_bagfile_information or None
    warnings: list
    metadata_state: str = 'ok'  # 'ok' | 'missing' | 'malformed' | 'standalone' (a storage file given alone)


def find_bag(path) -> Path:
    """A run directory -> its ``bag/``; a bag dir or storage file -> itself."""
    p = Path(path).expanduser()
    if not p.exists():
        raise BagError(f'{p}: no such file or directory')
    if p.is_dir() and (p / 'bag').is_dir():
        return p / 'bag'
    return p


def load_metadata(mpath: Path) -> tuple:
    """``(rosbag2_bagfile_information, problem)`` of a metadata.yaml: ``(dict, '')`` when it is
    usable, else ``(None, what is wrong)`` -- never raises."""
    try:
        import yaml
        text = mpath.read_text(encoding='utf-8')
        doc = yaml.load(text, Loader=getattr(yaml, 'CSafeLoader', yaml.SafeLoader))
    except UnicodeDecodeError:
        return None, 'not UTF-8 text'
    except OSError as exc:
        return None, f'cannot be read ({exc.strerror or exc})'
    except Exception as exc:  # noqa: BLE001 - any YAML problem
        mark = getattr(exc, 'problem_mark', None)
        where = f' at line {mark.line + 1}' if mark is not None else ''
        return None, f'not valid YAML: {exc.__class__.__name__}{where}'
    if doc is None:
        return None, 'empty'
    if not isinstance(doc, dict):
        return None, f'a YAML {type(doc).__name__}, not a mapping with rosbag2_bagfile_information'
    meta = doc.get('rosbag2_bagfile_information')
    if not isinstance(meta, dict):
        return None, 'no rosbag2_bagfile_information mapping'
    rel = meta.get('relative_file_paths', [])
    if rel is not None and not isinstance(rel, list):
        return None, 'relative_file_paths is not a list'
    return meta, ''


def malformed_warning(mpath: Path, problem: str, bag: Path) -> str:
    return (f'{mpath} is malformed ({problem}); scanning the storage files instead -- '
            f'run `./free recover {bag}` to rewrite it')


def resolve_bag(path) -> BagRef:
    p = find_bag(path)
    warns: list[str] = []
    if p.is_file():
        suffix = p.suffix.lower()
        if p.name == 'metadata.yaml':
            return resolve_bag(p.parent)
        if suffix not in ('.mcap', '.db3'):
            raise BagError(f'{p}: not a bag (expected a bag directory, a .mcap or a .db3 file)')
        storage = 'mcap' if suffix == '.mcap' else 'sqlite3'
        # a file of a rosbag2 bag: its directory's metadata.yaml, when that lists it
        meta, _ = load_metadata(p.parent / 'metadata.yaml') if (p.parent / 'metadata.yaml').is_file() else (None, '')
        if meta is not None and p.name in [Path(str(r)).name for r in meta.get('relative_file_paths') or []]:
            return BagRef(p.parent, storage, [p], meta, warns)
        return BagRef(p.parent, storage, [p], None, warns, 'standalone')
    meta = None
    state = 'missing'
    mpath = p / 'metadata.yaml'
    if mpath.is_file():
        meta, problem = load_metadata(mpath)
        if meta is None:
            state = 'malformed'
            warns.append(malformed_warning(mpath, problem, p))
        else:
            state = 'ok'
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
        what = 'malformed metadata.yaml' if state == 'malformed' else 'no usable metadata.yaml'
        if mc and not db:
            files, storage = mc, 'mcap'
        elif db and not mc:
            files, storage = db, 'sqlite3'
        elif mc and db:
            raise BagError(f'{p}: both .mcap and .db3 files and {what}; pass one file')
        elif state == 'malformed':
            raise BagError(f'{p}: no bag here (malformed metadata.yaml, no .mcap or .db3 file)')
        else:
            raise BagError(f'{p}: no bag here (no metadata.yaml, .mcap or .db3 file)')
    if storage not in ('mcap', 'sqlite3'):
        storage = 'mcap' if files[0].name.endswith(('.mcap', '.mcap.zstd')) else 'sqlite3'
    return BagRef(p, storage, files, meta, warns, state)


def missing_warning(bag: Path) -> str:
    return (f'{bag}: metadata.yaml missing -- the recorder did not close the bag '
            f'(killed?); run `./free recover {bag}` to repair it')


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
