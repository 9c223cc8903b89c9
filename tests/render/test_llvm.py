"""Finding a libLLVM that Dr.Jit can use (LLVM 15 crashes it; DESIGN.md section 8)."""

import pytest

from focalstack.render import llvm


@pytest.mark.parametrize("path, major", [
    ("/usr/lib/x86_64-linux-gnu/libLLVM-19.so", 19),
    ("/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1", 19),
    ("/usr/lib/x86_64-linux-gnu/libLLVM-14.0.6.so.1", 14),
    ("/usr/lib/llvm-17/lib/libLLVM.so", 17),
    ("/opt/homebrew/opt/llvm/lib/libLLVM.18.dylib", 18),
    ("/usr/lib/libfoo.so", None),
])
def test_version_from_file_name(path, major):
    assert llvm.llvm_major(path) == major


def test_newest_usable_library_is_chosen(tmp_path, monkeypatch):
    for name in ("libLLVM-15.so", "libLLVM-17.so", "libLLVM-19.so", "libLLVM-14.so"):
        (tmp_path / name).write_bytes(b"")
    monkeypatch.setattr(llvm, "_SEARCH", (str(tmp_path / "libLLVM*.so*"),))
    monkeypatch.delenv("DRJIT_LIBLLVM_PATH", raising=False)
    assert [m for m, _ in llvm.candidates()] == [19, 17]
    assert llvm.find_libllvm().endswith("libLLVM-19.so")
    assert llvm.configure().endswith("libLLVM-19.so")
    import os
    assert os.environ["DRJIT_LIBLLVM_PATH"].endswith("libLLVM-19.so")


def test_explicit_setting_wins_and_missing_library_is_explained(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("DRJIT_LIBLLVM_PATH", "/somewhere/libLLVM-20.so")
    assert llvm.find_libllvm() == "/somewhere/libLLVM-20.so"
    monkeypatch.delenv("DRJIT_LIBLLVM_PATH")
    (tmp_path / "libLLVM-15.so").write_bytes(b"")
    monkeypatch.setattr(llvm, "_SEARCH", (str(tmp_path / "libLLVM*.so*"),))
    assert llvm.find_libllvm() is None
    assert llvm.main() == 1
    assert "libllvm19" in capsys.readouterr().err
