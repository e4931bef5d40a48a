"""demcal.errors' file guards: what every command uses to refuse a bad path before any work."""

from __future__ import annotations

import os
import stat

import pytest

from demcal import errors
from demcal.errors import DemcalError, prepare_output_dir, prepare_output_file, read_text, strict_json, write_atomic


def test_read_text_names_each_kind_of_bad_path(tmp_path):
    (tmp_path / "ok.csv").write_text("a,b\n1,2\n")
    assert read_text(tmp_path / "ok.csv", field="f") == "a,b\n1,2\n"
    (tmp_path / "bom.csv").write_bytes(b"\xef\xbb\xbfa\n")
    assert read_text(tmp_path / "bom.csv", field="f") == "a\n"  # Excel's BOM is not part of the header
    cases = {"missing.csv": "no such file", "dir": "is a directory", "bin.csv": "binary file",
             "latin1.csv": "not UTF-8", "fifo": "not a regular file"}
    (tmp_path / "dir").mkdir()
    (tmp_path / "bin.csv").write_bytes(b"\x00\x01\x02" * 10)
    (tmp_path / "latin1.csv").write_bytes("caf\xe9\n".encode("latin-1"))
    os.mkfifo(tmp_path / "fifo")
    for name, needle in cases.items():
        with pytest.raises(DemcalError, match=needle) as info:
            read_text(tmp_path / name, field="--in")
        assert info.value.field == "--in" and "\n" not in str(info.value)


def test_read_text_refuses_a_huge_file(tmp_path, monkeypatch):
    monkeypatch.setattr(errors, "MAX_TEXT_BYTES", 100)
    (tmp_path / "big.csv").write_text("x\n" * 100)
    with pytest.raises(DemcalError, match="is it the right file"):
        read_text(tmp_path / "big.csv", field="f")


def test_outputs_are_probed_and_folders_made(tmp_path):
    assert prepare_output_file(tmp_path / "new" / "deep" / "a.png", field="--png").parent.is_dir()
    assert prepare_output_dir(tmp_path / "out" / "run", field="--out").is_dir()
    (tmp_path / "file").write_text("")
    for call, needle in ((lambda: prepare_output_file(tmp_path, field="--png"), "is a directory"),
                         (lambda: prepare_output_file(tmp_path / "file" / "a.png", field="--png"), "is a file"),
                         (lambda: prepare_output_file(tmp_path / "a.jpg", field="--png", suffixes=(".png",)),
                          "should end in .png"),
                         (lambda: prepare_output_dir(tmp_path / "file", field="--out"), "is a file"),
                         (lambda: prepare_output_dir("/proc/demcal-probe/run", field="--out"), "cannot write")):
        with pytest.raises(DemcalError, match=needle):
            call()
    assert not list(tmp_path.rglob(".demcal-probe-*"))  # the probe file is removed


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders; the /proc and file-parent "
                                              "cases above cover it")
def test_a_read_only_folder_is_refused(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        with pytest.raises(DemcalError, match="cannot write into"):
            prepare_output_dir(ro, field="--out")
    finally:
        ro.chmod(0o700)


def test_write_atomic_keeps_the_usual_mode_and_leaves_nothing_on_failure(tmp_path):
    path = write_atomic(tmp_path / "a.txt", "hello")
    assert path.read_text() == "hello"
    assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~errors._umask()
    path.chmod(0o640)
    write_atomic(path, b"again")
    assert stat.S_IMODE(path.stat().st_mode) == 0o640 and path.read_bytes() == b"again"

    with pytest.raises(TypeError):
        write_atomic(tmp_path / "b.txt", object())  # type: ignore[arg-type]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]


def test_strict_json_writes_null_for_nan():
    assert strict_json({"a": float("nan"), "b": [1.0, float("inf")], "c": "x"}, indent=None) == \
        '{"a": null, "b": [1.0, null], "c": "x"}'
