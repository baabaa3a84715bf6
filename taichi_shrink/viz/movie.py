"""Frames to files: MP4 movies streamed through ffmpeg, PNG stills, and the live output
that the run loop drives while the simulation runs.

- :class:`MovieWriter` converts RGB frames to yuv420p planes (:mod:`.yuv`) and pipes them,
  from a background thread, to ffmpeg (imageio-ffmpeg's bundled binary, at a lower
  priority than the simulation), which writes H.264 (libx264), yuv420p, ``+faststart``:
  an MP4 a browser plays. Frames are not kept in
  memory beyond a short queue. The movie is written under a temporary name beside the
  target and renamed when closed, so a file under the final name is always whole.
- :func:`write_png` writes a still atomically (temporary file + rename).
- :class:`LiveOutput` decides at which strains it wants a state (:meth:`LiveOutput.next_strain`),
  renders it (:class:`~taichi_shrink.viz.frames.FrameRenderer`) and appends it to the movie
  and/or writes the snapshot stills.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import queue
import subprocess
import tempfile
import threading
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import OutputPathError, ParameterError
from ..lattice import Lattice
from ..runfile import check_writable
from .yuv import check_planes, rgb_to_yuv420p, yuv420p_size

__all__ = ["MovieWriter", "write_png", "LiveOutput", "snapshot_name", "MOVIE_SUFFIXES", "check_fps",
           "check_frame_every"]

log = logging.getLogger(__name__)

#: a movie of more frames than this (until / frame_every) is warned about before the run
MANY_FRAMES = 10_000
#: the highest frame rate a movie may have [1/s] (this ffmpeg's MP4 writes a frame rate of 0
#: for 1,000 and beyond; 240 is the highest in common use)
MAX_FPS = 240

#: file name endings accepted for movies (all MP4 containers)
MOVIE_SUFFIXES = (".mp4", ".m4v")


def warn_many_frames(frame_every: float, n: int, until: float, up_to: str = "",
                     default: str = "until / 200") -> None:
    """The warning about a movie of ``n`` frames, more than :data:`MANY_FRAMES`, at
    ``frame_every`` to strain ``until`` (``up_to``: "up to " where the run may end before;
    ``default``: how the default interval is named)."""
    log.warning("parameter 'frame_every' = %g gives a movie of %s%d frames to strain %g (at most one per time "
                "step; ~20 ms each at L = 80 and 1024 x 1024 pixels); the default, %s, gives 201",
                frame_every, up_to, n, until, default)


def _publish(tmp: str | Path, path: Path) -> None:
    """Give a finished temporary file the usual permissions (mkstemp makes it 0600) and
    move it to its name."""
    mask = os.umask(0)
    os.umask(mask)
    os.chmod(tmp, 0o666 & ~mask)
    os.replace(tmp, path)


def _check_movie_path(path: str | Path) -> Path:
    p = Path(path)
    if p.suffix.lower() not in MOVIE_SUFFIXES:
        raise ParameterError(f"movie file {str(p)!r}: the name must end in {' or '.join(MOVIE_SUFFIXES)} "
                             f"(an H.264 MP4 is written)")
    return check_writable(p, "movie file")


def _check_frame(frame: np.ndarray, size: tuple[int, int] | None = None) -> np.ndarray:
    f = np.asarray(frame)
    if f.dtype != np.uint8 or f.ndim != 3 or f.shape[2] != 3:
        raise ParameterError(f"a frame must be an (H, W, 3) uint8 array; got {f.dtype} {f.shape}")
    if size is not None and f.shape[:2] != size:
        raise ParameterError(f"frame of {f.shape[1]} x {f.shape[0]} pixels; this movie's frames are "
                             f"{size[1]} x {size[0]}")
    return np.ascontiguousarray(f)


def check_fps(fps) -> float:
    """``fps`` [frames/s] if it is a frame rate a movie may have (0 < fps <= MAX_FPS), else
    a ParameterError naming it."""
    if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not math.isfinite(fps) \
            or not 0 < fps <= MAX_FPS:
        raise ParameterError(f"parameter 'fps' = {fps!r} is out of range; allowed: 0 < fps <= {MAX_FPS}")
    return float(fps)


def check_frame_every(frame_every) -> float:
    """``frame_every`` (the imposed-strain interval between movie frames) if it is
    positive and finite, else a ParameterError naming it."""
    if isinstance(frame_every, bool) or not isinstance(frame_every, (int, float)) \
            or not math.isfinite(frame_every) or frame_every <= 0:
        raise ParameterError(f"parameter 'frame_every' = {frame_every!r} is out of range; "
                             f"allowed: 0 < frame_every")
    return float(frame_every)


class MovieWriter:
    """Streams RGB frames into an H.264 MP4 (BT.601 limited range, tagged as such).

    Parameters
    ----------
    path : the movie file (``.mp4``); checked and its folder created at construction
    fps : frames per second of the movie (0 < fps <= MAX_FPS)
    crf : x264 constant rate factor (quality, 0-51, lower is better)
    preset : x264 speed preset (``ultrafast`` ... ``veryslow``)
    nice : how much lower than this process ffmpeg runs (0-19). The simulation's threads
        wait for each other at every pass of a time step, so an encoder that takes a core
        from one of them stalls all; at a lower priority it takes less (measured:
        benchmarks/OPTIMISATION.md, entry 15).
    queue_frames : frames handed to ffmpeg by a background thread (>= 1): :meth:`append`
        returns once the frame is queued, so the caller does not wait while ffmpeg reads
        the previous frames; it waits only when this many are already queued. At most
        ``queue_frames + 1`` frames are held in memory (OPTIMISATION.md, entry 29).

    Each frame is converted to yuv420p by :func:`~taichi_shrink.viz.yuv.rgb_to_yuv420p`
    (a Taichi kernel when the runtime is up) and piped as such: half the bytes of RGB, and
    no conversion in ffmpeg (OPTIMISATION.md, entry 36). ffmpeg (imageio-ffmpeg's bundled
    binary, one encoding thread) starts with the first frame, whose size fixes the
    movie's (width and height must be even for yuv420p). Use
    as a context manager or call :meth:`close`. An error of ffmpeg's (it stopped, the disk
    is full) is raised by the next :meth:`append` or by :meth:`close`.
    """

    def __init__(self, path: str | Path, fps: float = 30, *, crf: int = 20, preset: str = "ultrafast",
                 nice: int = 10, queue_frames: int = 2) -> None:
        check_fps(fps)
        if isinstance(queue_frames, bool) or not isinstance(queue_frames, int) or queue_frames < 1:
            raise ParameterError(f"parameter 'queue_frames' = {queue_frames!r} is out of range; "
                                 f"allowed: an integer >= 1")
        self.path = _check_movie_path(path)
        self.fps = float(fps)
        self.crf = int(crf)
        self.preset = str(preset)
        self.nice = int(nice)
        self.n_frames = 0
        self.size: tuple[int, int] | None = None     # (H, W)
        self._proc: subprocess.Popen | None = None
        self._errors = None
        self._tmp: Path | None = None
        self._closed = False
        self._queue: queue.Queue = queue.Queue(maxsize=queue_frames)
        self._feeder: threading.Thread | None = None
        self._failure: BaseException | None = None
        self._written = False

    def ffmpeg_command(self, height: int, width: int, out: str | Path, piped: str = "yuv420p") -> list[str]:
        """The ffmpeg command line that encodes frames of height x width pixels, piped as
        raw ``piped`` frames (this writer pipes yuv420p; ``rgb24`` leaves the conversion to
        ffmpeg: ``benchmarks/bench_encoder.py`` compares the two), into the MP4 ``out``."""
        import imageio_ffmpeg
        return [imageio_ffmpeg.get_ffmpeg_exe(), "-y", "-loglevel", "error", "-nostdin",
                "-f", "rawvideo", "-pix_fmt", piped, "-s", f"{width}x{height}", "-r", f"{self.fps:g}",
                "-i", "pipe:0", "-an", "-c:v", "libx264", "-preset", self.preset, "-crf", str(self.crf),
                "-threads", "1", "-pix_fmt", "yuv420p", "-colorspace", "smpte170m", "-color_range", "tv",
                "-movflags", "+faststart", "-f", "mp4", str(out)]

    def _start(self, height: int, width: int) -> None:
        if height % 2 or width % 2:
            raise ParameterError(f"movie frames must have even width and height for yuv420p; "
                                 f"got {width} x {height} pixels")
        fd, tmp = tempfile.mkstemp(prefix="." + self.path.stem + ".", suffix=".tmp" + self.path.suffix,
                                   dir=self.path.parent)
        os.close(fd)
        self._tmp = Path(tmp)
        cmd = self.ffmpeg_command(height, width, self._tmp)
        nice = self.nice

        def lower_priority() -> None:       # runs in the child before ffmpeg starts
            if nice > 0:
                os.nice(nice)
        self._errors = tempfile.TemporaryFile()
        self._proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.DEVNULL,
                                      stderr=self._errors, preexec_fn=lower_priority)
        self.size = (height, width)
        self._feeder = threading.Thread(target=self._feed, name="movie-feeder", daemon=True)
        self._feeder.start()

    def _feed(self) -> None:
        """The background thread: writes queued frames to ffmpeg's stdin until None comes;
        after a failure it keeps draining the queue (so that no caller blocks) and drops
        the frames."""
        while True:
            f = self._queue.get()
            if f is None:
                return
            if self._failure is None:
                try:
                    self._proc.stdin.write(memoryview(f).cast("B"))
                except BaseException as exc:        # noqa: BLE001 -- reported by append/close
                    self._failure = exc

    def _failure_error(self) -> BaseException:
        exc = self._failure
        if isinstance(exc, OSError):                  # a broken pipe: ffmpeg stopped
            return OutputPathError(f"movie file {str(self.path)!r}: ffmpeg stopped: {self._stderr()}")
        return exc

    def append(self, frame: np.ndarray, yuv: np.ndarray | None = None) -> None:
        """Add one (H, W, 3) uint8 RGB frame; every frame must have the first one's size.

        The frame is converted to yuv420p planes here (:func:`~taichi_shrink.viz.yuv.rgb_to_yuv420p`),
        or ``yuv`` holds them already (``FrameRenderer.render(..., yuv=...)``: then it is
        queued as it is and must not be changed afterwards). The planes are written by a
        background thread; the caller may reuse ``frame`` at once.
        """
        if self._closed:
            raise ParameterError(f"movie {str(self.path)!r} is already closed")
        f = _check_frame(frame, self.size)
        if self._proc is None:
            self._start(*f.shape[:2])
        if self._failure is not None:
            self.close()                              # raises the failure, drops the file
        if yuv is None:
            yuv = rgb_to_yuv420p(f)
        else:
            check_planes(yuv, *f.shape[:2])
        self._queue.put(yuv)
        self.n_frames += 1

    def _stderr(self) -> str:
        if self._errors is None:
            return ""
        self._errors.seek(0)
        return self._errors.read().decode(errors="replace").strip()[-500:]

    def close(self) -> Path | None:
        """Finish the movie and move it to its name; returns the path (None: no frames)."""
        if self._closed:
            return self.path if self._written else None
        self._closed = True
        if self._proc is None:
            log.warning("movie %s: no frames, nothing written", self.path)
            return None
        try:
            self._queue.put(None)
            self._feeder.join()
            try:
                self._proc.stdin.close()
            except BrokenPipeError:
                pass
            code = self._proc.wait()
            if self._failure is not None:
                raise self._failure_error() from None
            if code != 0:
                raise OutputPathError(f"movie file {str(self.path)!r}: ffmpeg failed (exit {code}): "
                                      f"{self._stderr()}")
            _publish(self._tmp, self.path)
            self._written = True
        except BaseException:
            if self._proc.poll() is None:
                self._proc.kill()
            self._discard()
            raise
        finally:
            self._errors.close()
        log.info("wrote movie %s (%d frames, %g fps)", self.path, self.n_frames, self.fps)
        return self.path

    def abort(self) -> None:
        """Stop without a movie: ffmpeg killed, its temporary file removed, nothing left
        under the movie's name (a writer closed already is left as it is)."""
        if self._closed:
            return
        self._closed = True
        if self._proc is None:
            return
        self._proc.kill()
        self._failure = self._failure or OSError("aborted")     # the feeder drops what is queued
        self._queue.put(None)
        self._feeder.join()
        self._proc.wait()
        with contextlib.suppress(OSError):
            self._proc.stdin.close()
        self._errors.close()
        self._discard()

    def _discard(self) -> None:
        if self._tmp is not None:
            try:
                self._tmp.unlink()
            except OSError:
                pass

    def __enter__(self) -> "MovieWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        # a movie of a run that failed half-way is still a whole, playable file
        self.close()


def write_png(path: str | Path, frame: np.ndarray) -> Path:
    """Write an (H, W, 3) uint8 frame as PNG, atomically (temporary file + rename). The
    bytes depend on the pixels only (no time stamp)."""
    import imageio.v3 as iio
    f = _check_frame(frame)
    p = check_writable(path, "image file")
    fd, tmp = tempfile.mkstemp(prefix="." + p.name + ".", suffix=".tmp", dir=p.parent)
    os.close(fd)
    try:
        iio.imwrite(tmp, f, extension=".png")
        _publish(tmp, p)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    return p


def snapshot_name(mode: str, strain: float) -> str:
    """File name of the still of ``mode`` at a requested snapshot ``strain``."""
    return f"{mode}_eps{strain:.6f}.png"


def _get(state: Any, name: str):
    if isinstance(state, Mapping):
        return state.get(name)
    return getattr(state, name, None)


class LiveOutput:
    """Movie frames and snapshot stills taken while the simulation runs.

    The run loop asks :meth:`next_strain` and calls :meth:`update` with the state at the
    first time step whose strain is >= that value; :meth:`close` at the end.

    Parameters
    ----------
    lattice, eps_th : the layer and its beams' breaking strains (see FrameRenderer)
    movie : the MP4 to write (None: no movie)
    fps : frames per second of the movie
    frame_every : imposed-strain interval between movie frames (default ``until / 200``);
        frames at strains 0, frame_every, 2 frame_every, ... up to ``until``
    mode : rendering mode of the movie and the stills (``strain``, ``cracks``,
        ``fragments``, ``lattice``)
    snapshot_at : strains at which to write PNG stills (with the colour bar in mode
        ``strain``), named :func:`snapshot_name` in ``snapshot_dir`` (default: the current
        folder)
    width : frame width [pixels] (default ~10 px per lattice unit)
    until : final strain of the run (checks ``snapshot_at``; ends the frame series)
    """

    def __init__(self, lattice: Lattice, eps_th: np.ndarray | float, *, movie: str | Path | None = None,
                 fps: float = 30, frame_every: float | None = None, mode: str = "strain",
                 snapshot_at: Iterable[float] = (), snapshot_dir: str | Path | None = None,
                 width: int | None = None, until: float | None = None) -> None:
        self.lattice = lattice
        self.eps_th = eps_th
        self.movie_path = None if movie is None else Path(movie)
        self.fps = fps
        self.frame_every = frame_every
        self.mode = mode
        self.snapshot_at = tuple(snapshot_at)
        self.snapshot_dir = Path(".") if snapshot_dir is None else Path(snapshot_dir)
        self.width = width
        self.until = until
        self._validated = False
        self._renderer = None
        self._writer: MovieWriter | None = None
        self._next_frame = math.inf
        self._pending: list[float] = []
        self.written: list[Path] = []     #: snapshot stills written so far
        self._closed = False

    # ------------------------------------------------------------- checking
    def validate(self) -> "LiveOutput":
        """Check everything that can fail before the simulation starts (mode, width, fps,
        frame interval, snapshot strains against ``until``, writable movie and snapshot
        paths); raises ParameterError / OutputPathError. Returns self."""
        if self._validated:
            return self
        from .frames import check_mode, check_width
        check_mode(self.mode)
        self.width = check_width(self.width, self.lattice.L)
        until = self.until
        if until is not None and (not isinstance(until, (int, float)) or not math.isfinite(until) or until <= 0):
            raise ParameterError(f"parameter 'until' = {until!r} is out of range; allowed: 0 < until")
        strains = []
        for s in self.snapshot_at:
            if isinstance(s, bool) or not isinstance(s, (int, float, np.floating)) or not math.isfinite(s) or s < 0:
                raise ParameterError(f"parameter 'snapshot_at' = {s!r} is not allowed; give strains >= 0")
            if until is not None and s > until * (1 + 1e-12):
                raise ParameterError(f"parameter 'snapshot_at' = {s:g} is beyond 'until' = {until:g}; "
                                     f"allowed: 0 <= snapshot_at <= until")
            strains.append(float(s))
        names = [snapshot_name(self.mode, s) for s in strains]
        if len(set(names)) != len(names):
            raise ParameterError(f"parameter 'snapshot_at' = {', '.join(f'{s:g}' for s in strains)} "
                                 f"repeats a strain")
        self._pending = sorted(strains)
        if self._pending:
            d = self.snapshot_dir
            try:
                d.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise OutputPathError(f"snapshot directory {str(d)!r} cannot be created: "
                                      f"{exc.strerror or exc}") from None
            if not d.is_dir():
                raise OutputPathError(f"snapshot directory {str(d)!r} cannot be written: not a folder")
            check_writable(d / names[0], "snapshot")   # creates a file there to see
        if self.movie_path is not None:
            fe = self.frame_every
            if fe is None:
                if until is None:
                    raise ParameterError("parameter 'frame_every' must be given when 'until' is not")
                fe = until / 200.0
            self.frame_every = check_frame_every(fe)
            if until is not None and until / self.frame_every > MANY_FRAMES:
                warn_many_frames(self.frame_every, math.floor(until / self.frame_every) + 1, until,
                                 "up to ", "until / 200")
            self._writer = MovieWriter(self.movie_path, self.fps)   # checks fps and the path
            import imageio_ffmpeg
            try:
                imageio_ffmpeg.get_ffmpeg_exe()
            except RuntimeError as exc:
                raise OutputPathError(f"movie file {str(self.movie_path)!r}: ffmpeg is not available "
                                      f"({exc})") from None
            self._next_frame = 0.0
        self._validated = True
        return self

    # -------------------------------------------------------------- running
    @property
    def n_frames(self) -> int:
        """Movie frames written so far."""
        return 0 if self._writer is None else self._writer.n_frames

    def _slack(self, target: float) -> float:
        # strains are sums of floating-point steps: accept a state a hair below a target
        return 1e-9 * max(abs(target), self.frame_every or 0.0, 1e-12)

    def next_strain(self) -> float:
        """The next strain at which a state is wanted (inf: none)."""
        if not self._validated:
            self.validate()
        nxt = self._next_frame
        if self._pending:
            nxt = min(nxt, self._pending[0])
        return nxt - self._slack(nxt) if math.isfinite(nxt) else math.inf

    def update(self, state: Any) -> None:
        """Render ``state`` for every movie frame / snapshot due at its strain.

        ``state`` has (as attributes or keys) ``strain``, ``displacement`` (N, 2) [cm],
        ``rotation`` (N,) [rad], ``broken`` (B,) bool, ``beam_strain`` (B,) and
        ``broken_fraction``.
        """
        if self._closed:
            raise ParameterError("this live output is closed")
        if not self._validated:
            self.validate()
        strain = float(_get(state, "strain"))
        frame_due = math.isfinite(self._next_frame) and \
            strain >= self._next_frame - self._slack(self._next_frame)
        snaps = []
        while self._pending and strain >= self._pending[0] - self._slack(self._pending[0]):
            snaps.append(self._pending.pop(0))
        if not frame_due and not snaps:
            return
        kw = dict(displacement=_get(state, "displacement"), rotation=_get(state, "rotation"),
                  broken=_get(state, "broken"), beam_strain=_get(state, "beam_strain"), strain=strain,
                  broken_fraction=_get(state, "broken_fraction"))
        for key in ("displacement", "rotation"):
            if kw[key] is not None and not np.all(np.isfinite(kw[key])):
                # a blown-up state: leave the error to the simulation's own checks
                log.warning("state at strain %.6g has non-finite %s: no frame drawn", strain, key)
                return
        renderer = self._get_renderer()
        if frame_due:
            planes = np.empty(yuv420p_size(renderer.height, renderer.width), dtype=np.uint8)
            self._writer.append(renderer.render(self.mode, yuv=planes, **kw), planes)
            # the first frame strictly after this state (a state a hair below a frame's
            # strain counts as that frame)
            k = math.floor((strain + self._slack(strain)) / self.frame_every) + 1
            nxt = k * self.frame_every
            if self.until is not None and nxt > self.until * (1 + 1e-9) + self._slack(self.until):
                nxt = math.inf
            self._next_frame = nxt
        for s in snaps:
            frame = renderer.render(self.mode, colorbar=(self.mode == "strain"), **kw)
            path = write_png(self.snapshot_dir / snapshot_name(self.mode, s), frame)
            self.written.append(path)
            log.info("wrote snapshot %s (strain %.6g)", path, strain)

    def resume(self, strain: float, states: dict[float, Any]) -> None:
        """Go on with a run that resumes from a checkpoint at ``strain``: the stills of the
        snapshot strains it has passed are drawn again from the states the checkpoint kept
        (``states``: snapshot strain -> state, see :class:`~taichi_shrink.simulation.Observer`),
        the same pictures as the uninterrupted run's. A movie cannot go on, since its
        frames before ``strain`` are not kept: ParameterError."""
        if not self._validated:
            self.validate()
        if self._writer is not None:
            raise ParameterError(f"movie {str(self.movie_path)!r} cannot go on in a run resumed from its "
                                 f"checkpoint at strain {strain:.6g}, whose earlier frames are not kept; "
                                 f"resume without the movie, or remove the checkpoint to start afresh")
        while self._pending and self._pending[0] - self._slack(self._pending[0]) <= strain:
            s = self._pending[0]
            if s in states:
                self.update(states[s])             # draws s, and any other still due there
            if self._pending and self._pending[0] == s:
                self._pending.pop(0)
                log.warning("snapshot strain %g was passed before the checkpoint at strain %.6g, which "
                            "holds no state of it: no still", s, strain)

    def prepare(self) -> "LiveOutput":
        """Validate, build the renderer and compile the kernels the run will draw with now,
        so that none of it falls inside the simulation's timing: throw-away frames of the
        rest state, drawn as a movie frame (with its yuv420p planes) when there is a movie
        and as a still when stills are due. Needs Taichi initialised. Optional: the first
        :meth:`update` does it otherwise."""
        self.validate()
        b = self.lattice.n_beams
        rest = dict(beam_strain=np.zeros(b), broken=np.zeros(b, dtype=bool))
        if self._writer is not None:
            renderer = self._get_renderer()
            planes = np.empty(yuv420p_size(renderer.height, renderer.width), dtype=np.uint8)
            renderer.render(self.mode, yuv=planes, **rest)
        if self._pending:
            self._get_renderer().render(self.mode, colorbar=(self.mode == "strain"), **rest)
        return self

    def _get_renderer(self):
        if self._renderer is None:
            from .frames import FrameRenderer
            self._renderer = FrameRenderer(self.lattice, self.eps_th, self.width)
        return self._renderer

    def close(self) -> None:
        """Finish the movie; warn about snapshot strains never reached."""
        if self._closed:
            return
        self._closed = True
        try:
            if self._writer is not None:
                self._writer.close()
        finally:
            if self._renderer is not None:
                self._renderer.close()
                self._renderer = None
        if self._pending:
            log.warning("snapshot strains never reached: %s", ", ".join(f"{s:g}" for s in self._pending))

    def __enter__(self) -> "LiveOutput":
        return self.validate()

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close()
