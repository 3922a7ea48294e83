"""What a sweep found, as one JSON object (``sweep.json``, ``--json``).

Keys: ``cases`` (closed-loop runs the sweep's results hold), ``boundary`` (one row per
search: maneuver, speed_mps, law, vehicle, mu, seed, lift_onset_deg,
rollover_onset_deg - null where the bracket holds no onset - plus brackets and
notes), ``ratios`` (each law's onsets over ``off``'s at the same manoeuvre, speed,
vehicle, mu, seed), ``never_worse_violations`` (a law turned the open-loop no-lift
into a lift, or a lift into a rollover, at the same manoeuvre, speed, amplitude,
vehicle, mu, seed), ``errors`` (error rows), and where the files are.
"""
from __future__ import annotations

from tools.sweep.case import outcome_level

LEVEL_NAMES = ("no lift", "lift", "rollover")
TWIN_FIELDS = ("maneuver", "speed_mps", "amplitude_deg", "vehicle", "mu", "seed", "duration_s", "rate_hz")
SITE_FIELDS = ("maneuver", "speed_mps", "vehicle", "mu", "seed")


def never_worse_violations(rows: list[dict]) -> list[dict]:
    """Cases where a law did worse than open loop (see the module docstring)."""
    off = {tuple(r[f] for f in TWIN_FIELDS): outcome_level(r) for r in rows if r["law"] == "off"}
    out = []
    for r in rows:
        if r["law"] == "off":
            continue
        base = off.get(tuple(r[f] for f in TWIN_FIELDS))
        level = outcome_level(r)
        if base is None or level is None:
            continue
        if (base == 0 and level >= 1) or (base == 1 and level == 2):
            out.append({**{f: r[f] for f in TWIN_FIELDS[:6]}, "law": r["law"], "calibration": r["calibration"],
                        "open_loop": LEVEL_NAMES[base], "closed_loop": LEVEL_NAMES[level],
                        "case_key": r["case_key"]})
    return sorted(out, key=lambda v: (v["maneuver"], v["law"], v["speed_mps"], v["amplitude_deg"]))


def _ratio(a: float | None, b: float | None) -> float | None:
    return round(a / b, 3) if a is not None and b else None


def onset_ratios(boundary: list[dict]) -> list[dict]:
    """Each law's onset amplitudes as a multiple of ``off``'s at the same site."""
    off = {tuple(b[f] for f in SITE_FIELDS): b for b in boundary if b["law"] == "off"}
    out = []
    for b in boundary:
        ref = off.get(tuple(b[f] for f in SITE_FIELDS))
        if b["law"] == "off" or ref is None:
            continue
        out.append({**{f: b[f] for f in SITE_FIELDS}, "law": b["law"],
                    "lift_ratio": _ratio(b["lift_onset_deg"], ref["lift_onset_deg"]),
                    "rollover_ratio": _ratio(b["rollover_onset_deg"], ref["rollover_onset_deg"])})
    return out


def error_rows(rows: list[dict]) -> list[dict]:
    return [{"case_key": r["case_key"], "maneuver": r["maneuver"], "speed_mps": r["speed_mps"],
             "amplitude_deg": r["amplitude_deg"], "law": r["law"], "error": r.get("error")}
            for r in rows if r.get("status") != "ok"]


def sweep_object(spec_dict: dict, version: str, cluster: str, rows: list[dict], boundary: list[dict],
                 ran: int, reused: int, engine_failures: list[str], outputs: dict) -> dict:
    return {
        "version": version,
        "cluster": cluster,
        "spec": spec_dict,
        "cases": len(rows),
        "cases_run": ran,
        "cases_reused": reused,
        "complete": not engine_failures,
        "engine_failures": engine_failures,
        "boundary": boundary,
        "ratios": onset_ratios(boundary),
        "never_worse_violations": never_worse_violations(rows),
        "errors": error_rows(rows),
        "outputs": outputs,
    }


def boundary_notes(boundary: list[dict]) -> list[str]:
    """One line per search with something to say (non-monotonic, no onset, error rows)."""
    return [f"{b['maneuver']} {b['speed_mps']:g} m/s {b['law']}: {note}"
            for b in boundary for note in b["notes"]]


def envelope_table(boundary: list[dict], ratios: list[dict], laws: list[str]) -> str:
    """Markdown, one row per (manoeuvre, vehicle, mu, seed, speed): each law's lift / rollover
    onset in deg, with its ratio to ``off`` in brackets; "-" where the bracket holds no onset."""
    rat = {tuple(r[f] for f in SITE_FIELDS) + (r["law"],): r for r in ratios}
    by_site: dict[tuple, dict] = {}
    for b in boundary:
        by_site.setdefault(tuple(b[f] for f in SITE_FIELDS), {})[b["law"]] = b

    def cell(b: dict | None, r: dict, which: str) -> str:
        v = None if b is None else b[f"{which}_onset_deg"]
        if v is None:
            return "-"
        x = r.get(f"{'lift' if which == 'lift' else 'rollover'}_ratio")
        return f"{v:.2f}" + (f" ({x:.2f}×)" if x is not None else "")
    head = "| manoeuvre | v [m/s] | " + " | ".join(f"{law} lift | {law} rollover" for law in laws) + " |"
    lines = [head, "| --- | --- |" + " --- | --- |" * len(laws)]
    for site in sorted(by_site, key=lambda k: (k[0], k[1], str(k[2:]))):
        cells = []
        for law in laws:
            b, r = by_site[site].get(law), rat.get(site + (law,), {})
            cells += [cell(b, r, "lift"), cell(b, r, "rollover")]
        lines.append(f"| {site[0]} | {site[1]:g} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
