"""Atomic files and folders: whole or not at all, old output kept until the new one is complete."""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import textwrap
import threading
from pathlib import Path

import pytest

from helixopt.core import atomic
from helixopt.core.atomic import (
    atomic_path,
    exchange_supported,
    replace_folder,
    write_bytes_atomic,
    write_text_atomic,
)
from helixopt.core.exceptions import ConfigError

OWNED = ("a.txt", "b.txt")


def _hidden(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


# ------------------------------------------------------------------------------------------------
# Files
# ------------------------------------------------------------------------------------------------
def test_a_file_is_replaced_whole_and_leaves_no_temporary(tmp_path):
    p = write_text_atomic(tmp_path / "x.json", "old")
    write_bytes_atomic(p, b"new")
    assert p.read_text() == "new"
    assert sorted(q.name for q in tmp_path.iterdir()) == ["x.json"]


def test_a_failed_write_keeps_the_old_file(tmp_path):
    p = write_text_atomic(tmp_path / "x.csv", "old")
    with pytest.raises(RuntimeError, match="halfway"), atomic_path(p) as tmp:
        assert tmp.suffix == ".csv" and tmp.parent == tmp_path
        tmp.write_text("half")
        raise RuntimeError("halfway")
    assert p.read_text() == "old"
    assert sorted(q.name for q in tmp_path.iterdir()) == ["x.csv"]


def test_two_file_writers_never_collide_and_a_reader_sees_whole_files(tmp_path):
    path = tmp_path / "f.txt"
    write_text_atomic(path, "w0-" + "x" * 20000)
    errors: list[BaseException] = []
    seen: set[str] = set()
    done = threading.Event()

    def writer(tag: str) -> None:
        try:
            for i in range(150):
                write_text_atomic(path, f"{tag}{i}-" + "x" * 20000)
        except BaseException as exc:  # noqa: BLE001 - reported below
            errors.append(exc)

    def reader() -> None:
        while not done.is_set():
            text = path.read_text()
            seen.add(text.split("-")[0][:1])
            if not text.endswith("x" * 20000):
                errors.append(AssertionError(f"a partial file: {len(text)} chars"))

    threads = [threading.Thread(target=writer, args=(t,)) for t in "ab"]
    r = threading.Thread(target=reader)
    r.start()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    done.set()
    r.join()
    assert not errors, errors[:3]
    assert path.read_text().startswith(("a149-", "b149-"))
    assert sorted(q.name for q in tmp_path.iterdir()) == ["f.txt"]


# ------------------------------------------------------------------------------------------------
# Folders
# ------------------------------------------------------------------------------------------------
def _fill(folder: Path, text: str) -> None:
    for name in OWNED:
        (folder / name).write_text(text)


def test_replace_folder_creates_then_replaces_whole(tmp_path):
    out = tmp_path / "out"
    with replace_folder(out, owned=OWNED) as tmp:
        _fill(tmp, "one")
    with replace_folder(out, owned=OWNED) as tmp:
        (tmp / "a.txt").write_text("two")  # b.txt is not carried over: the folder is replaced
    assert sorted(os.listdir(out)) == ["a.txt"] and (out / "a.txt").read_text() == "two"
    assert _hidden(tmp_path) == []


def test_a_failure_before_the_swap_keeps_the_old_folder(tmp_path):
    out = tmp_path / "out"
    with replace_folder(out, owned=OWNED) as tmp:
        _fill(tmp, "old")
    with pytest.raises(RuntimeError, match="halfway"), replace_folder(out, owned=OWNED) as tmp:
        (tmp / "a.txt").write_text("new")
        raise RuntimeError("halfway")
    assert [(out / n).read_text() for n in OWNED] == ["old", "old"]
    assert _hidden(tmp_path) == []


def test_foreign_files_cwd_and_files_are_refused(tmp_path, monkeypatch):
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    with (
        pytest.raises(ConfigError, match=r"notes\.txt.*did not write"),
        replace_folder(out, owned=OWNED),
    ):
        pass
    assert (out / "notes.txt").read_text() == "mine"
    (tmp_path / "file").write_text("x")
    with pytest.raises(ConfigError, match="not a folder"), replace_folder(tmp_path / "file"):
        pass
    monkeypatch.chdir(out)
    with pytest.raises(ConfigError, match="working directory"), replace_folder(out):
        pass
    with pytest.raises(ConfigError, match="working directory"), replace_folder(tmp_path):
        pass


def test_a_symlinked_folder_is_replaced_where_it_points(tmp_path):
    real = tmp_path / "real"
    with replace_folder(real, owned=OWNED) as tmp:
        _fill(tmp, "old")
    (tmp_path / "link").symlink_to(real)
    with replace_folder(tmp_path / "link", owned=OWNED) as tmp:
        _fill(tmp, "new")
    assert (tmp_path / "link").is_symlink() and (real / "a.txt").read_text() == "new"


def test_the_rename_fallback_replaces_whole_too(tmp_path, monkeypatch):
    monkeypatch.setattr(atomic, "_RENAMEAT2", None)  # as on macOS: no atomic exchange
    out = tmp_path / "out"
    for text in ("one", "two"):
        with replace_folder(out, owned=OWNED) as tmp:
            _fill(tmp, text)
    assert [(out / n).read_text() for n in OWNED] == ["two", "two"]
    assert _hidden(tmp_path) == []


_WRITER = textwrap.dedent(
    """
    import sys, time
    from pathlib import Path
    from helixopt.core.atomic import replace_folder
    out, tag, n, ready = Path(sys.argv[1]), sys.argv[2], int(sys.argv[3]), sys.argv[4]
    for i in range(n):
        with replace_folder(out, owned=("a.txt", "b.txt")) as tmp:
            for name in ("a.txt", "b.txt"):
                (tmp / name).write_text(f"{tag}{i}-" + "x" * 50000)
            if ready != "-":
                Path(ready).write_text("writing")
                time.sleep(60)  # killed here, halfway: the new folder is complete, not swapped
    """
)


def _writer(out: Path, tag: str, n: int, ready: str = "-") -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", _WRITER, str(out), tag, str(n), ready])


def test_a_killed_writer_leaves_the_old_folder_whole(tmp_path, kill_when_ready):
    out = tmp_path / "out"
    with replace_folder(out, owned=OWNED) as tmp:
        _fill(tmp, "old")
    ready = tmp_path / "ready"
    proc = _writer(out, "k", 1, str(ready))
    kill_when_ready(proc, ready, "the writer")
    assert [(out / n).read_text() for n in OWNED] == ["old", "old"]
    # the dead writer's complete-but-unswapped folder is left hidden beside it, never read
    assert [n for n in _hidden(tmp_path) if ".helixopt-new-" in n]
    with replace_folder(out, owned=OWNED) as tmp:  # and the next write proceeds
        _fill(tmp, "next")
    assert (out / "a.txt").read_text() == "next"


@pytest.mark.skipif(
    not sys.platform.startswith("linux") or not exchange_supported(tempfile.gettempdir()),
    reason="needs renameat2(RENAME_EXCHANGE)",
)
def test_two_writer_processes_and_a_reader_thread(tmp_path):
    out = tmp_path / "out"
    with replace_folder(out, owned=OWNED) as tmp:
        _fill(tmp, "s0-" + "x" * 50000)
    errors: list[str] = []
    reads = [0]
    done = threading.Event()

    def reader() -> None:
        while not done.is_set():
            try:
                for name in OWNED:
                    text = (out / name).read_text()
                    if not text.endswith("x" * 50000):
                        errors.append(f"{name}: partial ({len(text)} chars)")
                reads[0] += 1
            except OSError as exc:  # the folder or a file missing: must never happen
                errors.append(repr(exc))

    r = threading.Thread(target=reader)
    r.start()
    procs = [_writer(out, tag, 40) for tag in "pq"]
    codes = [p.wait(timeout=240) for p in procs]
    done.set()
    r.join()
    assert codes == [0, 0]  # no FileExistsError or any other failure in either writer
    assert not errors, errors[:5]
    assert reads[0] > 10
    last = {(out / n).read_text()[:3] for n in OWNED}
    assert last in ({"p39"}, {"q39"})  # the last writer wins, with both of its files
    assert _hidden(tmp_path) == []
