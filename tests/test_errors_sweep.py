"""One-line errors of ``taichi-shrink sweep`` and ``report`` found by the error-handling
audit: a peer that is not a Dask scheduler, a bad scheduler address, bounds of the report's
options, and sweep options that were accepted or misnamed.

Every check here happens before Taichi starts and before anything is written.
"""

from __future__ import annotations

import contextlib
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from taichi_shrink.errors import ParameterError

ENV = {**os.environ, "ENABLE_TAICHI_HEADER_PRINT": "0"}
#: a tiny sweep (never simulated: every case stops before the runs)
TINY = ["--L", "6", "--delta", "0", "--samples", "1", "--until", "0.004", "--threads", "1", "--batch", "1"]


def cli(*argv: str) -> int:
    """The ``taichi-shrink`` command, in this process."""
    from taichi_shrink.cli import main
    return main(list(argv))


def one_line_error(capsys, *words: str) -> str:
    """The error printed: one line, no traceback, holding every one of ``words``."""
    err = capsys.readouterr().err.strip()
    assert err.startswith("taichi-shrink: error:") and "\n" not in err, err
    for w in words:
        assert w in err, err
    return err


# ------------------------------------------------------------- Dask peers
@contextlib.contextmanager
def fake_peer(reply: bytes | None):
    """A TCP server on 127.0.0.1 that is not a Dask scheduler: it accepts connections and
    then says nothing (``reply`` None, as ``python -m http.server`` waiting for a request
    line) or sends ``reply`` (another protocol). Yields its address."""
    srv = socket.socket()
    srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    srv.bind(("127.0.0.1", 0))
    srv.listen(16)
    srv.settimeout(0.2)
    stop = threading.Event()
    conns: list[socket.socket] = []

    def serve() -> None:
        while not stop.is_set():
            try:
                c, _ = srv.accept()
            except OSError:
                continue
            conns.append(c)
            if reply is not None:
                with contextlib.suppress(OSError):
                    c.sendall(reply)

    t = threading.Thread(target=serve, daemon=True)
    t.start()
    try:
        yield f"tcp://127.0.0.1:{srv.getsockname()[1]}"
    finally:
        stop.set()
        t.join(2)
        for c in conns:
            c.close()
        srv.close()


SILENT = None
HTTP_400 = b"HTTP/1.1 400 Bad Request\r\nContent-Length: 0\r\nConnection: close\r\n\r\n"


def sweep_process(tmp_path: Path, *argv: str, timeout: float = 90) -> tuple[int, str, float]:
    """``python -m taichi_shrink sweep TINY *argv --out tmp_path/never``: (exit status,
    stderr, seconds)."""
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-m", "taichi_shrink", "sweep", *TINY, *argv, "--out",
                        str(tmp_path / "never"), "-q"], env=ENV, capture_output=True, text=True, timeout=timeout)
    return r.returncode, r.stderr, time.monotonic() - t0


@pytest.mark.parametrize("reply", [SILENT, HTTP_400], ids=["silent", "http-400"])
def test_a_peer_that_is_not_a_dask_scheduler_is_refused_in_time(tmp_path, reply):
    """A peer that accepts the connection and then never answers used to hang the sweep
    past any --scheduler-timeout; one that answers in another protocol gave a traceback
    (_ArrayMemoryError from inside distributed) and then a second one from Client.__del__."""
    pytest.importorskip("distributed")
    with fake_peer(reply) as address:
        rc, err, wall = sweep_process(tmp_path, "--scheduler", address, "--scheduler-timeout", "1")
    assert rc == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("taichi-shrink: error:"), err
    for w in ("'--scheduler'", address, "cannot be reached within 1 s", "not a Dask scheduler", "--workers"):
        assert w in err, err
    assert "Traceback" not in err and "Exception ignored" not in err
    assert wall < 30                 # timeout 1 s + margin 2 s + start-up; it used to hang
    assert not (tmp_path / "never").exists()


@pytest.mark.parametrize("address", ["notanaddress", "tcp://127.0.0.1:PORT"])
def test_a_bad_scheduler_address_leaves_no_client_behind(tmp_path, address):
    """A malformed address or a refused port: the message, and no traceback from
    Client.__del__ at exit (it used to wait 2 x the timeout, then print one)."""
    pytest.importorskip("distributed")
    if "PORT" in address:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            address = address.replace("PORT", str(s.getsockname()[1]))
    rc, err, _ = sweep_process(tmp_path, "--scheduler", address, "--scheduler-timeout", "1")
    assert rc == 2, err
    assert len(err.strip().splitlines()) == 1, err
    assert "cannot be reached" in err and repr(address) in err
    assert "Traceback" not in err and "Exception ignored" not in err
    assert not (tmp_path / "never").exists()


def test_connect_scheduler_gives_up_and_closes_its_client():
    """In this process: the ParameterError within the timeout plus the margin, and the
    connecting thread and the half-built client are gone afterwards."""
    pytest.importorskip("distributed")
    from taichi_shrink.sweep.runner import CONNECT_MARGIN, connect_scheduler
    with fake_peer(SILENT) as address:
        t0 = time.monotonic()
        with pytest.raises(ParameterError, match="no Dask handshake within 0.5 s"):
            connect_scheduler(address, 0.5)
        assert time.monotonic() - t0 < 0.5 + CONNECT_MARGIN + 3
        deadline = time.monotonic() + 5
        while any(t.name == "dask-connect" for t in threading.enumerate()) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not any(t.name == "dask-connect" for t in threading.enumerate())


def test_an_empty_scheduler_address_is_refused(tmp_path, capsys):
    assert cli("sweep", *TINY, "--scheduler", "", "--out", str(tmp_path / "never"), "-q") == 2
    one_line_error(capsys, "'--scheduler' = ''", "empty", "tcp://host:8786")
    assert not (tmp_path / "never").exists()


@pytest.mark.parametrize("value", ["inf", "nan", "0"])
def test_scheduler_timeout_out_of_range(tmp_path, capsys, value):
    assert cli("sweep", *TINY, "--scheduler", "tcp://127.0.0.1:1", "--scheduler-timeout", value,
               "--out", str(tmp_path / "never"), "-q") == 2
    one_line_error(capsys, "'--scheduler-timeout'", value, "out of range", "> 0 s")
    assert not (tmp_path / "never").exists()


# --------------------------------------------------------------- sweep options
def test_scheduler_timeout_without_a_scheduler_is_refused(tmp_path, capsys):
    out = tmp_path / "never"
    assert cli("sweep", *TINY, "--workers", "1", "--scheduler-timeout", "5", "--out", str(out), "-q") == 2
    one_line_error(capsys, "'--scheduler-timeout' = 5.0", "without '--scheduler'", "--scheduler ADDRESS")
    cfg = tmp_path / "s.toml"
    cfg.write_text(f"L = 6\nuntil = 0.004\n[sweep]\nsamples = 1\nscheduler_timeout = 4\nout = '{out}'\n")
    assert cli("sweep", "--config", str(cfg), "-q") == 2
    one_line_error(capsys, "'--scheduler-timeout' = 4", "without '--scheduler'")
    assert not out.exists()


def test_the_files_scheduler_timeout_goes_with_the_files_scheduler(tmp_path):
    """--workers on the command line overrides the file's scheduler, and its timeout with it."""
    from taichi_shrink.sweep.cli import build_parser, spec_from_args
    cfg = tmp_path / "s.toml"
    cfg.write_text(f"L = 6\nuntil = 0.004\n[sweep]\nsamples = 1\nscheduler = 'tcp://127.0.0.1:1'\n"
                   f"scheduler_timeout = 4\nout = '{tmp_path / 'sw'}'\n")
    opts = spec_from_args(build_parser().parse_args(["sweep", "--config", str(cfg), "--workers", "2"]))[1]
    assert (opts["workers"], opts["scheduler"]) == (2, None)
    opts = spec_from_args(build_parser().parse_args(["sweep", "--config", str(cfg)]))[1]
    assert (opts["scheduler"], opts["scheduler_timeout"]) == ("tcp://127.0.0.1:1", 4.0)


@pytest.mark.parametrize("until, every, words", [
    ("0.004", "1", ["'--checkpoint-every' = 1.0", "0 < checkpoint_every < until = 0.004"]),
    ("0.004", "0.004", ["'--checkpoint-every' = 0.004", "< until = 0.004"]),
    ("0.004,0.005", "0.0045", ["'--checkpoint-every' = 0.0045", "< until = 0.004 (the smallest until"]),
    ("0.004", "0", ["'--checkpoint-every' = 0.0", "0 < checkpoint_every"]),
    ("0.004", "nan", ["'--checkpoint-every' = nan", "0 < checkpoint_every"]),
])
def test_checkpoint_every_must_be_below_until(tmp_path, capsys, until, every, words):
    """As ``run`` does: 0 < checkpoint_every < until, the smallest until of the sweep."""
    argv = [a if a != "0.004" else until for a in TINY]
    assert cli("sweep", *argv, "--workers", "1", "--checkpoint-every", every,
               "--out", str(tmp_path / "never"), "-q") == 2
    one_line_error(capsys, "out of range", *words)
    assert not (tmp_path / "never").exists()


def test_an_empty_out_is_refused(tmp_path, capsys, monkeypatch):
    """``--out ""`` used to write the sweep into the current folder."""
    monkeypatch.chdir(tmp_path)
    assert cli("sweep", *TINY, "--workers", "1", "--out", "", "-q") == 2
    one_line_error(capsys, "'--out' = ''", "empty", "--out DIR")
    (tmp_path / "s.toml").write_text("L = 6\nuntil = 0.004\n[sweep]\nsamples = 1\nout = ''\n")
    assert cli("sweep", "--config", "s.toml", "--workers", "1", "-q") == 2
    one_line_error(capsys, "'--out' = ''", "empty")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.toml"]
    from taichi_shrink.params import Params
    from taichi_shrink.sweep import SweepSpec
    from taichi_shrink.sweep.runner import run_sweep
    with pytest.raises(ParameterError, match="'--out' = '' is empty"):
        run_sweep(SweepSpec.make(Params(L=6, until=0.004), {"delta": [0.0]}, 1), "", workers=1)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.toml"]


@pytest.mark.parametrize("line, words", [
    ('samples = "one"', ["'--samples' = 'one'", "must be an integer"]),
    ("samples = true", ["'--samples' = True", "must be an integer"]),
    ("samples = 2.5", ["'--samples' = 2.5", "must be an integer"]),
    ("samples = 0", ["'--samples' = 0", "out of range", ">= 1"]),
    ('samples = 1\nbase_seed = "x"', ["'--base-seed' = 'x'", "must be an integer"]),
    ('samples = 1\nbatch = "x"', ["'--batch' = 'x'", "must be an integer"]),
    ('samples = 1\nworkers = "x"', ["'--workers' = 'x'", "must be an integer"]),
])
def test_sweep_table_values_of_the_wrong_type(tmp_path, capsys, line, words):
    """A [sweep] value of the wrong type is called that, not "out of range"."""
    out = tmp_path / "never"
    cfg = tmp_path / "s.toml"
    cfg.write_text(f"L = 6\nuntil = 0.004\n[sweep]\n{line}\nout = '{out}'\n")
    assert cli("sweep", "--config", str(cfg), "-q") == 2
    err = one_line_error(capsys, *words)
    if "must be an integer" in words:
        assert "out of range" not in err
    assert not out.exists()


# ------------------------------------------------------------------- report
@pytest.mark.parametrize("argv, words", [
    (["--grid", "10000000000"], ["'--grid' = 10000000000", "2 <= grid <= 100000"]),
    (["--grid", "100001"], ["'--grid' = 100001", "2 <= grid <= 100000"]),
    (["--grid", "1"], ["'--grid' = 1", "2 <= grid"]),
    (["--per-decade", "100000000"], ["'--per-decade' = 100000000.0", "0 < per_decade <= 1000"]),
    (["--per-decade", "inf"], ["'--per-decade' = inf", "per_decade <= 1000"]),
    (["--per-decade", "nan"], ["'--per-decade' = nan", "0 < per_decade"]),
    (["--bootstrap", "1000000000"], ["'--bootstrap' = 1000000000", "0 <= bootstrap <= 100000"]),
    (["--bootstrap=-1"], ["'--bootstrap' = -1", "0 <= bootstrap"]),
])
def test_report_options_have_upper_bounds_checked_first(tmp_path, capsys, argv, words):
    """Checked before the folder is even looked at (it does not exist here) and before
    anything is written: --grid 1e10 used to end in _ArrayMemoryError, --per-decade 1e8
    in the OOM killer."""
    out = tmp_path / "figs"
    assert cli("report", str(tmp_path / "no-sweep"), "--out", str(out), "-q", *argv) == 2
    one_line_error(capsys, "out of range", *words)
    assert not out.exists()


def test_report_bounds_themselves_are_allowed():
    from taichi_shrink.sweep.report import MAX_BOOTSTRAP, MAX_GRID, MAX_PER_DECADE, Report
    rep = Report(grid=MAX_GRID, per_decade=MAX_PER_DECADE, n_bootstrap=MAX_BOOTSTRAP)
    assert (rep.grid, rep.per_decade, rep.n_bootstrap) == (100_000, 1000.0, 100_000)


def test_report_help_states_the_bounds(capsys):
    from taichi_shrink.sweep.cli import build_parser
    with pytest.raises(SystemExit):
        build_parser().parse_args(["report", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "2 <= N <= 100000" in text and "0 < B <= 1000" in text and "0 <= N <= 100000" in text


def test_report_on_a_directory_named_like_a_run_file(tmp_path, capsys):
    """A folder ``sub.h5`` in a sweep folder is called a directory, not "does not exist"."""
    d = tmp_path / "sweep"
    (d / "sub.h5").mkdir(parents=True)
    out = tmp_path / "figs"
    assert cli("report", str(d), "--out", str(out), "-q") == 2
    one_line_error(capsys, "sub.h5", "is a directory, not a run file")
    assert not out.exists()


def test_report_on_a_file_instead_of_a_folder(tmp_path, capsys):
    f = tmp_path / "run.h5"
    f.write_bytes(b"")
    out = tmp_path / "figs"
    assert cli("report", str(f), "--out", str(out), "-q") == 2
    one_line_error(capsys, "sweep folder", "run.h5", "is a file, not a folder")
    assert not out.exists()


def test_a_run_file_of_a_newer_format_stops_the_sweep_unchanged(tmp_path, capsys):
    """A finished run whose file a newer taichi-shrink wrote (format version 999) is not
    redone and overwritten: the sweep stops, naming the file, and the file is unchanged."""
    import h5py
    d = tmp_path / "sweep"
    assert cli("sweep", *TINY, "--workers", "1", "--out", str(d), "-q") == 0
    (run,) = sorted(d.glob("*.h5"))
    with h5py.File(run, "a") as f:
        f.attrs["format_version"] = 999
    before = run.read_bytes()
    capsys.readouterr()
    assert cli("sweep", *TINY, "--workers", "1", "--out", str(d), "-q") == 2
    one_line_error(capsys, run.name, "format version 999", "made by a newer taichi-shrink",
                   "the sweep stops rather than redo it")
    assert run.read_bytes() == before
