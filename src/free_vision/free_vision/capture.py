"""Frame sources for the camera node: a V4L2/USB device, a video file, a folder of photos.

Plain Python (OpenCV).  Every source has ``open() -> bool``, ``read() -> (frame, status)``
and ``close()``; ``status`` is one of :data:`OK`, :data:`UNREADABLE` (skip this frame:
counted by the caller), :data:`END` (end of file / folder: nothing more unless ``loop``)
and :data:`DISCONNECTED` (device gone or not opened: the caller reopens with back-off).
Nothing here raises on bad input; ``last_error`` says what went wrong.

The folder source re-processes a thesis-style image series (Fig. 4.10: one photo per
pressure) in natural file-name order (``img2.png`` before ``img10.png``).
"""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np

try:
    import cv2
except ImportError:   # pragma: no cover
    cv2 = None

OK, UNREADABLE, END, DISCONNECTED = 'ok', 'unreadable_frame', 'end_of_file', 'disconnected'
IMAGE_SUFFIXES = ('.png', '.jpg', '.jpeg', '.bmp', '.tif', '.tiff', '.pgm', '.ppm')


def _natural_key(p: Path):
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r'(\d+)', p.name)]


class DeviceSource:
    """A V4L2 / USB camera through ``cv2.VideoCapture`` (``device``: index or /dev/video path)."""

    live = True

    def __init__(self, device, width: int = 640, height: int = 480, fps: float = 30.0,
                 exposure: float = -1.0, backend=None):
        self.device = device
        self.width, self.height, self.fps, self.exposure = int(width), int(height), float(fps), float(exposure)
        self.backend = backend
        self.cap = None
        self.last_error = ''
        self.applied: dict = {}
        self.index = 0

    def describe(self) -> str:
        return f'camera device {self.device}'

    def open(self) -> bool:
        self.close()
        dev = self.device
        if isinstance(dev, str) and dev.isdigit():
            dev = int(dev)
        if isinstance(dev, str) and not Path(dev).exists():
            self.last_error = f'{dev} does not exist (unplugged?)'
            return False
        backend = self.backend if self.backend is not None else getattr(cv2, 'CAP_V4L2', 0)
        cap = cv2.VideoCapture(dev, backend)
        if not cap.isOpened():
            self.last_error = f'OpenCV could not open {self.device}'
            cap.release()
            return False
        cap.set(cv2.CAP_PROP_FRAME_WIDTH, self.width)
        cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self.height)
        if self.fps > 0:
            cap.set(cv2.CAP_PROP_FPS, self.fps)
        if self.exposure >= 0:
            # V4L2: 1 = manual exposure mode (exposure in 100 µs units); backends may ignore it
            cap.set(cv2.CAP_PROP_AUTO_EXPOSURE, 1)
            cap.set(cv2.CAP_PROP_EXPOSURE, self.exposure)
        self.applied = {'width': cap.get(cv2.CAP_PROP_FRAME_WIDTH), 'height': cap.get(cv2.CAP_PROP_FRAME_HEIGHT),
                        'fps': cap.get(cv2.CAP_PROP_FPS), 'exposure': cap.get(cv2.CAP_PROP_EXPOSURE)}
        self.cap = cap
        return True

    def read(self):
        if self.cap is None:
            return None, DISCONNECTED
        ok, frame = self.cap.read()
        if not ok or frame is None:
            self.last_error = f'no frame from {self.device} (unplugged?)'
            self.close()
            return None, DISCONNECTED
        self.index += 1
        return frame, OK

    def close(self):
        if self.cap is not None:
            self.cap.release()
            self.cap = None


class VideoFileSource:
    """A video file (any container/codec OpenCV's FFmpeg reads); ``fps`` from the file."""

    live = False

    def __init__(self, path, loop: bool = False):
        self.path = Path(path)
        self.loop = bool(loop)
        self.cap = None
        self.last_error = ''
        self.fps = 0.0
        self.frame_count = 0
        self.index = 0
        self._bad_in_row = 0

    def describe(self) -> str:
        return f'video file {self.path}'

    def open(self) -> bool:
        self.close()
        if not self.path.is_file():
            self.last_error = f'video file {self.path} does not exist'
            return False
        cap = cv2.VideoCapture(str(self.path))
        if not cap.isOpened():
            self.last_error = f'OpenCV could not open video file {self.path}'
            cap.release()
            return False
        self.cap = cap
        self.fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
        self.frame_count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
        self.index = 0
        return True

    def read(self):
        if self.cap is None:
            return None, DISCONNECTED
        ok, frame = self.cap.read()
        if ok and frame is not None:
            self.index += 1
            self._bad_in_row = 0
            return frame, OK
        pos = int(self.cap.get(cv2.CAP_PROP_POS_FRAMES) or 0)
        if self.frame_count and pos < self.frame_count - 1 and self._bad_in_row < 10:
            self._bad_in_row += 1          # a broken frame in the middle: skip it
            self.cap.set(cv2.CAP_PROP_POS_FRAMES, pos + 1)
            self.index += 1
            self.last_error = f'unreadable frame {pos} in {self.path}'
            return None, UNREADABLE
        if self.loop and self.index > 0:
            self.cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
            self.index = 0
            return self.read()
        self.last_error = f'end of video file {self.path} after {self.index} frames'
        return None, END

    def close(self):
        if self.cap is not None:
            self.cap.release()
            self.cap = None


class FolderSource:
    """Photos in a folder (natural name order); ``pattern`` is a glob (default: image suffixes)."""

    live = False

    def __init__(self, path, pattern: str = '', loop: bool = False):
        self.path = Path(path)
        self.pattern = pattern
        self.loop = bool(loop)
        self.files: list = []
        self.pos = 0
        self.index = 0
        self.last_error = ''
        self.fps = 0.0

    def describe(self) -> str:
        return f'photo folder {self.path}'

    def open(self) -> bool:
        if not self.path.is_dir():
            self.last_error = f'photo folder {self.path} does not exist'
            return False
        files = sorted(self.path.glob(self.pattern)) if self.pattern else \
            [p for p in self.path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES]
        self.files = sorted((p for p in files if p.is_file()), key=_natural_key)
        if not self.files:
            self.last_error = f'no images in {self.path}' + (f' matching {self.pattern!r}' if self.pattern else '')
            return False
        self.pos = 0
        return True

    def read(self):
        if self.pos >= len(self.files):
            if self.loop and self.files:
                self.pos = 0
            else:
                self.last_error = f'end of photo folder {self.path} after {len(self.files)} files'
                return None, END
        p = self.files[self.pos]
        self.pos += 1
        self.index += 1
        frame = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        if frame is None or frame.size == 0:
            self.last_error = f'unreadable image {p}'
            return None, UNREADABLE
        if frame.dtype != np.uint8:
            frame = cv2.convertScaleAbs(frame, alpha=255.0 / max(1.0, float(frame.max())))
        return frame, OK

    def close(self):
        pass


def make_source(kind: str, device='0', path: str = '', width=640, height=480, fps=30.0, exposure=-1.0,
                loop=False, pattern=''):
    """'device' | 'file' | 'folder' → a source (ValueError for an unknown kind / missing path)."""
    if kind == 'device':
        return DeviceSource(device, width, height, fps, exposure)
    if not path:
        raise ValueError(f"source {kind!r} needs the parameter 'path'")
    if kind == 'file':
        return VideoFileSource(path, loop)
    if kind == 'folder':
        return FolderSource(path, pattern, loop)
    raise ValueError(f"source must be 'device', 'file' or 'folder', got {kind!r}")
