"""The kernel cache guard (app/kernel_cache.py): a changed kernel module drops every cached
kernel of the package, an unchanged tree keeps them, and a module without kernels changes
nothing. Run on a copy of a package's layout in a temporary directory, and once on a real
kernel: numba's own cache would run the stale code."""

import subprocess
import sys
import textwrap

from app import kernel_cache


def _tree(root):
    (root / "sub" / "__pycache__").mkdir(parents=True)
    (root / "__pycache__").mkdir()
    (root / "a_kernels.py").write_text("from numba import njit\n")
    (root / "sub" / "b_kernels.py").write_text("from numba import njit\n")
    (root / "server.py").write_text("import json\n")
    cached = [root / "__pycache__" / "a_kernels.f-1.py311.nbi",
              root / "sub" / "__pycache__" / "b_kernels.g-3.py311.1.nbc"]
    for path in cached:
        path.write_bytes(b"machine code")
    return cached


def test_a_changed_kernel_module_drops_the_whole_cache(tmp_path):
    cached = _tree(tmp_path)
    assert kernel_cache.check(tmp_path)  # no record yet: nothing is known to be current
    for path in cached:
        path.write_bytes(b"recompiled")
    assert not kernel_cache.check(tmp_path)
    assert all(path.exists() for path in cached)
    (tmp_path / "server.py").write_text("import json, os\n")  # not a kernel module
    assert not kernel_cache.check(tmp_path)
    (tmp_path / "sub" / "b_kernels.py").write_text("from numba import njit\nX = 2\n")
    assert kernel_cache.check(tmp_path)
    assert not any(path.exists() for path in cached)  # a's too: it may compile b's code in
    assert not kernel_cache.check(tmp_path)


def test_a_tree_where_the_record_cannot_be_written_is_not_an_error(tmp_path):
    """A read-only install: numba caches elsewhere, and the import must not fail (the record's
    directory is a file here, since permissions do not stop root)."""
    (tmp_path / "a_kernels.py").write_text("from numba import njit\n")
    (tmp_path / "__pycache__").write_text("not a directory")
    assert kernel_cache.check(tmp_path) is False
    assert kernel_cache.check(tmp_path) is False


def test_a_caller_compiled_before_its_callee_changed_runs_the_new_callee(tmp_path):
    """Without the guard numba keeps the caller's machine code, callee inlined, from before."""
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "callee.py").write_text("from numba import njit\n\n@njit(cache=True)\n"
                                   "def value():\n    return 1\n")
    (pkg / "caller.py").write_text(textwrap.dedent("""\
        from app import kernel_cache
        from pathlib import Path
        kernel_cache.check(Path(__file__).parent)
        from numba import njit
        from pkg.callee import value

        @njit(cache=True)
        def twice():
            return 2 * value()
        """))
    run = [sys.executable, "-c", "from pkg.caller import twice; print(twice())"]
    env_path = f"{tmp_path}:{':'.join(sys.path)}"
    assert subprocess.run(run, cwd=tmp_path, capture_output=True, text=True, check=True,
                          env={"PYTHONPATH": env_path}).stdout.strip() == "2"
    (pkg / "callee.py").write_text("from numba import njit\n\n@njit(cache=True)\n"
                                   "def value():\n    return 5\n")
    assert subprocess.run(run, cwd=tmp_path, capture_output=True, text=True, check=True,
                          env={"PYTHONPATH": env_path}).stdout.strip() == "10"
