"""Find a libLLVM that Dr.Jit's LLVM backend can use.

Dr.Jit crashes with LLVM 15 (``Cannot select: fminimum``) and works with LLVM 19
(``DESIGN.md`` section 8). :func:`configure` points ``DRJIT_LIBLLVM_PATH`` at the
newest usable library when the variable is unset; it must run before Dr.Jit is
imported, which :mod:`render` guarantees. :func:`main` (run by ``tools/ensure-llvm.sh``) prints the
chosen library, or explains what to install and exits with status 1.

This module imports nothing beyond the standard library.
"""

from __future__ import annotations

import glob
import os
import re
import sys

#: Oldest LLVM major version known to work with Dr.Jit here.
MIN_MAJOR = 16

_SEARCH = (
    "/usr/lib/x86_64-linux-gnu/libLLVM*.so*",
    "/usr/lib/aarch64-linux-gnu/libLLVM*.so*",
    "/usr/lib/llvm-*/lib/libLLVM*.so*",
    "/usr/lib64/libLLVM*.so*",
    "/usr/local/lib/libLLVM*.so*",
    "/opt/homebrew/opt/llvm/lib/libLLVM*.dylib",
    "/usr/local/opt/llvm/lib/libLLVM*.dylib",
)

INSTALL_HINT = ("Dr.Jit needs libLLVM >= %d for the llvm_* variants: install Debian's 'libllvm19' "
                "(apt-get install libllvm19) or set DRJIT_LIBLLVM_PATH to a libLLVM.so of version 16 or newer"
                % MIN_MAJOR)


def llvm_major(path: str) -> int | None:
    """LLVM major version read from a library file name, or ``None``."""
    name = os.path.basename(path)
    for pattern in (r"libLLVM-(\d+)", r"libLLVM\.so\.(\d+)", r"libLLVM\.(\d+)\.dylib", r"/llvm-(\d+)/"):
        match = re.search(pattern, name if not pattern.startswith("/") else path)
        if match:
            return int(match.group(1))
    return None


def candidates() -> list[tuple[int, str]]:
    """Usable libraries as ``(major, path)``, newest first."""
    found = {}
    for pattern in _SEARCH:
        for path in glob.glob(pattern):
            major = llvm_major(path)
            if major is not None and major >= MIN_MAJOR and os.path.isfile(path):
                found.setdefault(os.path.realpath(path), (major, path))
    return sorted(found.values(), key=lambda item: (-item[0], item[1]))


def find_libllvm() -> str | None:
    """``DRJIT_LIBLLVM_PATH`` if set, else the newest usable libLLVM, else ``None``."""
    configured = os.environ.get("DRJIT_LIBLLVM_PATH")
    if configured:
        return configured
    found = candidates()
    return found[0][1] if found else None


def configure() -> str | None:
    """Set ``DRJIT_LIBLLVM_PATH`` (when unset) to the newest usable libLLVM; return the path used."""
    path = find_libllvm()
    if path and "DRJIT_LIBLLVM_PATH" not in os.environ:
        os.environ["DRJIT_LIBLLVM_PATH"] = path
    return path


def main() -> int:
    path = find_libllvm()
    if path is None:
        print(f"focalstack: {INSTALL_HINT}", file=sys.stderr)
        return 1
    print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
