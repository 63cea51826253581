"""The package as a new user gets it: the wheel built from this tree holds every module and the
pages; installed in a fresh venv (its dependencies from the machine's pip index and cache), its
console script serves the console, the pages' scripts, the 3D view and the docs from a directory
with no source in it."""

import subprocess
import sys
import time
import tomllib
import zipfile
from pathlib import Path

import httpx
import pytest
from live_server import free_port

ROOT = Path(__file__).parents[1]


def test_setuptools_lists_every_package():
    """The wheel's package list is written out (see pyproject): a new package must be in it. The
    fast tier's guard for what the slow tier's wheel test checks on a real wheel."""
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    packages = {".".join(p.parent.relative_to(ROOT).parts) for p in (ROOT / "app").rglob("__init__.py")}
    packages |= {"app.static"}  # static/ mapped onto app.static
    packages |= set(config["package-data"])  # data-only packages (app.cells)
    assert packages == set(config["packages"]), packages ^ set(config["packages"])


def run(*cmd, **kwargs):
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=400, **kwargs)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-4000:]
    return out


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    dist = tmp_path_factory.mktemp("dist")
    run(sys.executable, "-m", "pip", "wheel", "--no-deps", "--quiet", "--wheel-dir", str(dist),
        str(ROOT))
    (built,) = dist.glob("dpso_teleop-*.whl")
    return built


@pytest.mark.slow
@pytest.mark.e2e
def test_the_wheel_holds_every_module_and_page(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    modules = {p.relative_to(ROOT).as_posix() for p in (ROOT / "app").rglob("*.py")}
    pages = {"app/static/" + p.relative_to(ROOT / "static").as_posix()
             for p in (ROOT / "static").rglob("*") if p.is_file() and "__pycache__" not in p.parts}
    assert modules <= names, sorted(modules - names)
    assert pages <= names, sorted(pages - names)
    entry = zipfile.ZipFile(wheel).read(next(n for n in names if n.endswith("entry_points.txt")))
    assert b"dpso-teleop = app.__main__:main" in entry


@pytest.mark.slow
@pytest.mark.e2e
@pytest.mark.timeout(900)
def test_installed_in_a_fresh_venv_it_serves_from_anywhere(wheel, tmp_path):
    venv = tmp_path / "venv"
    run(sys.executable, "-m", "venv", str(venv))
    run(str(venv / "bin" / "python"), "-m", "pip", "install", "--quiet", str(wheel))
    where = tmp_path / "elsewhere"  # no source here: what is served comes from the wheel
    where.mkdir()
    script = venv / "bin" / "dpso-teleop"
    assert "serve" in run(str(script), "--help", cwd=where).stdout
    port = free_port()
    proc = subprocess.Popen([str(script), "serve", "--port", str(port), "--operator-token", "t"],
                            cwd=where, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    base = f"http://127.0.0.1:{port}"
    try:
        # a fresh venv compiles the numba kernels first: 3.5 min on one quiet core here
        deadline = time.monotonic() + 480
        while True:
            assert proc.poll() is None, proc.stdout.read()
            try:
                if httpx.get(base + "/healthz", timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            assert time.monotonic() < deadline, "the installed station did not start"
            time.sleep(0.5)
        console = httpx.get(base + "/")
        assert console.status_code == 200 and "console.js" in console.text
        script_js = httpx.get(base + "/static/js/link.js")
        assert script_js.status_code == 200 and "export class TeleopLink" in script_js.text
        assert script_js.headers["content-type"].startswith(("text/javascript",
                                                             "application/javascript"))
        assert httpx.get(base + "/viser/").status_code == 200
        assert "swagger-ui" in httpx.get(base + "/docs").text
        assert (where / "dpso-state").is_dir()  # the default state dir, relative to the cwd
        assert not (where / "app").exists()
    finally:
        proc.terminate()
        proc.wait(timeout=20)
