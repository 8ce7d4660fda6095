"""`slam simulate`: a scenario's recording and ground truth written to a folder."""

from __future__ import annotations

from pathlib import Path

from frontends.sim.scenario import Scenario
from frontends.sim.simulator import SimulatedRun, Simulator
from slam.config import SlamConfig
from transport.service.configfile import CONFIG_DIR, dump_toml, load_model
from transport.wire import strict_json
from transport.wire.recording import RECORDING_NAME, write_measurements
from transport.wire.tum import write_tum


def simulate(scenario: Scenario, vessel: SlamConfig, out_dir: Path) -> SimulatedRun:
    """Writes recording.jsonl, ground_truth.tum, ground_truth_map.json and scenario.toml."""
    out_dir.mkdir(parents=True, exist_ok=True)
    run = Simulator(scenario, vessel).run()
    write_measurements(out_dir / RECORDING_NAME, vessel.vessel.name, run.measurements, run.arrivals)
    write_tum(
        out_dir / "ground_truth.tum", list(zip(run.truth_times, run.truth_poses, strict=True))
    )
    lat, lon, h = scenario.datum
    ground_truth_map = {
        "scenario": scenario.name,
        "datum": {"latitude_deg": lat, "longitude_deg": lon, "altitude_m": h},
        "frame": "map (ENU at datum)",
        "objects": run.ground_truth_map(),
    }
    (out_dir / "ground_truth_map.json").write_text(strict_json.dumps(ground_truth_map, indent=2))
    (out_dir / "scenario.toml").write_text(dump_toml(scenario))
    return run


def load_scenario(path_or_name: str | Path) -> Scenario:
    path = Path(path_or_name)
    if not path.suffix:
        path = CONFIG_DIR / "scenarios" / f"{path_or_name}.toml"
    return load_model(path, Scenario)


def scenario_names() -> list[str]:
    return sorted(p.stem for p in (CONFIG_DIR / "scenarios").glob("*.toml"))
