"""Deployment: the compose topology and its load balancer's routing (Docker cannot run here, so
docker/compose.yaml and docker/nginx.conf are parsed and the routing is worked out as nginx
would), the api-only mode the replicas run, and the Dockerfile's use of the wheel."""

import re
from pathlib import Path

import pytest
import yaml
from fastapi.testclient import TestClient
from live_server import station_settings

from app.robot import paper_robot
from app.server.app import create_app

DOCKER = Path(__file__).parents[1] / "docker"
COMPOSE = yaml.safe_load((DOCKER / "compose.yaml").read_text())
NGINX = (DOCKER / "nginx.conf").read_text()


def test_every_service_has_a_health_check_and_the_proxy_waits_for_them():
    services = COMPOSE["services"]
    assert set(services) == {"station", "api", "proxy"}
    for name, service in services.items():
        test = service["healthcheck"]["test"]
        assert test[0] == "CMD" and len(test) > 1, name
    assert services["proxy"]["depends_on"] == {"station": {"condition": "service_healthy"},
                                               "api": {"condition": "service_healthy"}}
    assert services["proxy"]["image"].startswith("nginx:")
    assert "--api-only" in services["api"]["command"]
    assert "--api-only" not in services["station"]["command"]
    assert re.fullmatch(r"\$\{DPSO_API_REPLICAS:-\d+\}", str(services["api"]["deploy"]["replicas"]))
    assert "./nginx.conf:/etc/nginx/nginx.conf:ro" in services["proxy"]["volumes"]
    assert services["station"]["volumes"] == ["station-state:/var/lib/dpso"]


def _locations(conf: str) -> list[tuple[str, str, str]]:
    """(modifier, path, body) of each location block of the server."""
    return re.findall(r"location\s+(=|~\*?|\^~)?\s*(\S+)\s*\{(.*?)\n\s*\}", conf, flags=re.S)


def route(path: str) -> str:
    """The block nginx picks for `path`: an exact match, else the longest prefix (no regex
    locations are used, which the assertion below keeps true)."""
    blocks = _locations(NGINX)
    assert all(mod in ("", "=") for mod, _, _ in blocks)
    exact = [body for mod, p, body in blocks if mod == "=" and p == path]
    if exact:
        return exact[0]
    prefixes = [(p, body) for mod, p, body in blocks if mod == "" and path.startswith(p)]
    return max(prefixes, key=lambda pb: len(pb[0]))[1]


@pytest.mark.parametrize("path, upstream", [
    ("/solve", "api"), ("/solve/batch", "api"), ("/fk", "api"),
    ("/", "station"), ("/robot", "station"), ("/ws/teleop", "station"), ("/viser/", "station"),
    ("/recordings", "station"), ("/docs", "station"), ("/solver", "station"),
])
def test_the_load_balancer_routes_rest_ik_to_the_replicas(path, upstream):
    assert re.search(rf"proxy_pass http://{upstream};", route(path))


def test_upstreams_and_websockets():
    assert re.search(r"upstream api \{\s*server api:8000", NGINX)
    assert re.search(r"upstream station \{\s*server station:8000;", NGINX)
    station = route("/ws/teleop")
    assert "proxy_set_header Upgrade $http_upgrade;" in station
    assert "proxy_set_header Connection $connection_upgrade;" in station
    assert "proxy_set_header Host $http_host;" in NGINX  # the station checks Origin against it
    assert "return 200" in route("/nginx-health")


def test_the_image_installs_the_wheel_and_runs_the_console_script():
    dockerfile = (DOCKER / "Dockerfile").read_text()
    stages = re.split(r"^FROM ", dockerfile, flags=re.M)[1:]
    assert len(stages) == 2 and "pip wheel" in stages[0]
    runtime = stages[1]
    assert "COPY --from=build /dist" in runtime and "pip install /dist/*.whl" in runtime
    assert not re.search(r"^COPY (app|static)", runtime, flags=re.M)  # no source at run time
    assert 'ENTRYPOINT ["dpso-teleop"]' in runtime


def test_api_only_is_the_rest_ik_alone():
    settings = station_settings(token=None, api_only=True)
    with TestClient(create_app(paper_robot(), settings)) as client:
        r = client.post("/solve", json={"position": [1.62, 1.62, -5.0], "rpy": [-1.57, 0.78, 0.78]})
        assert r.status_code == 200 and r.json()["reached"]
        assert client.post("/fk", json={"joints": [5, 0, 0, 0.5, 0.5, 0]}).status_code == 200
        health = client.get("/healthz").json()
        assert health["role"] == "api" and "operator" not in health
        assert client.get("/settings").json()["api_only"] is True
        assert client.get("/docs").status_code == 200
        for path in ("/", "/observer", "/viser/", "/recordings", "/schema/teleop"):
            assert client.get(path).status_code == 404, path
        assert not hasattr(client.app.state, "station")
