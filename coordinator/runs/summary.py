"""A run directory's summary.json: what ran, with which settings and versions, how long, and where it ended.

Core object: ``summarize`` (reads the runs' metrics, writes summary.json,
returns it). The summary names a shipped scenario by its name, never by a
path of this machine, so that it can be shared.
"""

from pathlib import Path

from scenarios.loader import Scenario, shown_source


def summarize(out: Path, scenario: Scenario, condition: str, seed: int, runs: list[int],
              wall: float, engine: str, extra: dict | None = None) -> dict:
    from coordinator import results

    final = {}
    for r in runs:
        dx = results.read_metrics(results.run_dir(out, r) / "metrics.csv")["dx"]
        final[str(r)] = float(results.smoothed(dx)[-1])
    summary = {
        "scenario": scenario.scenario.name,
        "scenario_file": shown_source(scenario.source),
        "settings": scenario.to_dict(),
        "condition": condition,
        "engine": engine,
        "seed": seed,
        "runs": len(runs),
        "episodes": scenario.episode.episodes,
        "versions": results.versions(),
        "wall_time_s": round(wall, 3),
        "final_smoothed_dx": final,
        "final_smoothed_dx_mean": sum(final.values()) / len(final),
        **(extra or {}),
    }
    results.write_summary(out, summary)
    return summary
