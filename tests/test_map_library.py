"""The site's own maps: ``CNR_MAPS_DIR`` loaded beside the bundled maps, uploads checked and
kept, a session on an uploaded map, and its policy solved in the background."""

from __future__ import annotations

from pathlib import Path

from fastapi.testclient import TestClient
from test_server_support import EX_H, OP_H, OP_ID, free_port, settings, wait_for

from maps.generate import generate_map
from maps.loader import dump_map_yaml
from server.app import create_app
from server.map_library import load_library


def _yaml(rooms: int = 4, seed: int = 1, name: str | None = None) -> str:
    text = dump_map_yaml(generate_map(rooms, seed=seed, cycles=0))
    if name is not None:
        old = generate_map(rooms, seed=seed, cycles=0).name
        text = text.replace(f"name: {old}", f"name: {name}", 1)
    return text


def test_folder_maps_load_beside_the_bundled_and_bad_files_are_named(tmp_path: Path) -> None:
    (tmp_path / "floor.yaml").write_text(_yaml(name="floor"))
    (tmp_path / "broken.yaml").write_text("format: cnr-map/1\nname: broken\nrooms: 3\n")
    (tmp_path / "mapA.yaml").write_text(_yaml(seed=2, name="mapA"))  # a bundled map's name
    (tmp_path / "notes.txt").write_text("not a map")
    lib = load_library(tmp_path)
    assert {"mapA", "mapC", "floor"} <= set(lib.worlds) and "broken" not in lib.worlds
    assert lib.worlds["mapA"].rooms != generate_map(4, seed=2, cycles=0).rooms  # bundled kept
    files = {Path(p.file).name for p in lib.problems}
    assert files == {"broken.yaml", "mapA.yaml"}
    assert any(p.field == "name" and "already taken" in p.reason for p in lib.problems)


def test_upload_check_session_and_restart(tmp_path: Path) -> None:
    cfg = settings(tmp_path, free_port(), viser_enabled=False)
    with TestClient(create_app(cfg)) as c:
        bad = c.post("/api/maps", headers=EX_H, json={"filename": "mine.yaml", "solve": False,
                                                       "text": "format: cnr-map/1\nname: x\n"})
        assert bad.status_code == 422
        problems = bad.json()["detail"]
        assert problems and all(p["file"] == "mine.yaml" for p in problems)
        assert {"rooms", "bounds"} & {p["field"] for p in problems}, problems
        assert c.post("/api/maps", headers=OP_H,
                      json={"text": _yaml(name="office"), "solve": False}).status_code == 403
        ok = c.post("/api/maps", headers=EX_H, json={"filename": "office.yaml",
                                                      "text": _yaml(name="office"),
                                                      "solve": False})
        assert ok.status_code == 201, ok.text
        assert ok.json()["name"] == "office" and ok.json()["planner"] == "fallback"
        clash = c.post("/api/maps", headers=EX_H, json={"text": _yaml(seed=5, name="office"),
                                                         "solve": False})
        assert clash.status_code == 422 and clash.json()["detail"][0]["field"] == "name"
        assert "office" in {m["name"] for m in c.get("/api/maps", headers=OP_H).json()}
        r = c.post("/api/sessions", json={"map": "office", "condition": "both",
                                          "operators": [OP_ID]}, headers=EX_H)
        assert r.status_code == 201, r.text
        assert c.post(f"/api/sessions/{r.json()['id']}/start", headers=EX_H).status_code == 200
    assert (cfg.maps_folder / "office.yaml").is_file()
    with TestClient(create_app(cfg)) as c:  # after a restart: still there, session too
        assert "office" in {m["name"] for m in c.get("/api/maps", headers=OP_H).json()}
        assert c.get(f"/api/sessions/{r.json()['id']}", headers=OP_H).json()["map"] == "office"


def test_an_uploaded_map_is_solved_in_the_background(tmp_path: Path) -> None:
    # Tiny solve settings: the test checks the job's plumbing, not the policy's quality.
    cfg = settings(tmp_path, free_port(), viser_enabled=False,
                   solve_args="--beliefs 6 --iterations 2 --upper-beliefs 10 "
                              "--upper-iterations 20 --workers 1")
    with TestClient(create_app(cfg)) as c:
        up = c.post("/api/maps", headers=EX_H, json={"text": _yaml(name="annex")})
        assert up.status_code == 201, up.text
        assert up.json()["solve"]["state"] == "solving"
        # Meanwhile a session on the map runs the fallback and says how far the solve is.
        r = c.post("/api/sessions", json={"map": "annex", "condition": "both",
                                          "operators": [OP_ID]}, headers=EX_H)
        assert r.status_code == 201, r.text
        assert r.json()["planner"] == "fallback" and r.json()["solve"]["map"] == "annex"

        def solved() -> dict | None:
            s = c.get("/api/maps/annex/solve", headers=OP_H).json()
            assert s["solve"]["state"] != "failed", s["solve"]["message"]
            return s if s["solve"]["state"] == "done" else None

        s = wait_for(solved, timeout_s=240.0, what="the background solve", poll_s=0.5)
        assert s["planner"] == "hierarchical" and s["policy_file"]
        assert s["solve"]["fraction"] == 1.0 and s["solve"]["tasks"], s


def test_a_failed_solve_says_why_and_keeps_the_fallback(tmp_path: Path, map_a) -> None:
    from server.solve_jobs import SolveJobs

    said: list[str] = []
    solved: list[str] = []
    jobs = SolveJobs(tmp_path, lambda w: solved.append(w.name), ("--beliefs", "0"))
    job = jobs.start(map_a, "mapA", echo=said.append)
    wait_for(lambda: job.state == "failed", timeout_s=60.0, what="the solve to fail")
    # cnr solve's own error, as the API, the panel and the demo's console show it.
    assert "n_beliefs must be an integer >= 1, got 0" in job.progress.snapshot()["message"]
    assert any(s.startswith("map mapA: solve failed, the fallback planner keeps driving: cnr "
                            "solve exited with 2") for s in said), said
    assert not solved and not (tmp_path / "policies").exists()


def test_uploading_a_bundled_map_again_solves_it_by_its_name(tmp_path: Path) -> None:
    # It was a 500: the upload looked for the map's file in the folder, and a bundled map
    # has none there.
    from maps import bundled_map_path

    cfg = settings(tmp_path, free_port(), viser_enabled=False,
                   solve_args="--beliefs 6 --iterations 2 --upper-beliefs 10 "
                              "--upper-iterations 20 --workers 1")
    with TestClient(create_app(cfg)) as c:
        r = c.post("/api/maps", headers=EX_H, json={
            "filename": "mapA.yaml", "text": bundled_map_path("mapA").read_text()})
        assert r.status_code == 201, r.text
        assert r.json()["name"] == "mapA" and r.json()["solve"]["state"] == "solving"
        assert not list(cfg.maps_folder.glob("mapA.*"))  # bundled: nothing copied


def test_the_demos_map_file_replaces_its_older_copy_and_needs_a_safe_name(tmp_path: Path
                                                                          ) -> None:
    from maps.fields import MapError
    from server.demo import demo_map

    cfg = settings(tmp_path, free_port(), viser_enabled=False)
    cfg.maps_folder.mkdir(parents=True)
    (cfg.maps_folder / "annex.json").write_text("{}")  # an older copy, another suffix
    floor = tmp_path / "floor.yaml"
    floor.write_text(_yaml(name="annex"))
    dm = demo_map(cfg, floor)
    assert dm.ref == str(cfg.maps_folder / "annex.yaml")
    assert sorted(p.name for p in cfg.maps_folder.iterdir()) == ["annex.yaml"]
    climbing = tmp_path / "climb.yaml"
    climbing.write_text(_yaml(name="../outside"))
    try:
        demo_map(cfg, climbing)
    except MapError as e:
        assert [p.field for p in e.problems] == ["name"], e.problems
    else:
        raise AssertionError("a map named '../outside' was accepted")
    assert not (cfg.maps_folder.parent / "outside.yaml").exists()
