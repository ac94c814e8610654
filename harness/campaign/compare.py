"""``harness campaign compare A B``: the scenarios whose outcome changed between two
campaigns of the same family and seed."""

from __future__ import annotations

from pathlib import Path

from harness.campaign.campaign import CampaignError, read_meta, read_runs


def _load(folder: Path) -> tuple[dict, dict[int, dict]]:
    meta = folder / "campaign.json"
    if not meta.is_file():
        raise CampaignError(folder, "", "not a campaign folder (no campaign.json)")
    return read_meta(meta), read_runs(folder / "runs.csv")


def compare(a: str | Path, b: str | Path) -> dict:
    """Changed outcomes, index by index, with the scenario file of each side (the
    failing side keeps one). ``regressions``: successes that became collisions."""
    a, b = Path(a), Path(b)
    (ma, ra), (mb, rb) = _load(a), _load(b)
    for k in ("family", "seed"):
        if ma.get(k) != mb.get(k):
            raise CampaignError(b, k, f"differs from {a}: {ma.get(k)!r} there, {mb.get(k)!r} here "
                                "(compare campaigns of the same family and seed)")
    notes = []
    if ma.get("family_digest") != mb.get("family_digest"):
        notes.append("the family or its base scenario changed between the two: the same index may be another "
                     "scenario")
    sa, sb = ma.get("shadow_pass"), mb.get("shadow_pass")
    if sa is not None and sb is not None and sa != sb:      # both rendered, both recorded
        notes.append(f"the EGL shadow pass asked for differs: {sa!r} in A, {sb!r} in B (see each summary.json's "
                     "shadow_pass_this_invocation for what ran)")
    changed = []
    for i in sorted(set(ra) & set(rb)):
        oa, ob = ra[i]["outcome"], rb[i]["outcome"]
        if oa != ob:
            files = [str(f) for f in (a / "scenarios" / f"{i:05d}.yaml", b / "scenarios" / f"{i:05d}.yaml")
                     if f.exists()]
            changed.append({"index": i, "a": oa, "b": ob, "scenario_files": files})
    reg = [c for c in changed if c["a"] == "success" and c["b"] == "collision"]
    return {"a": str(a), "b": str(b), "family": ma["family"], "seed": ma["seed"], "driver_a": ma["driver"],
            "driver_b": mb["driver"], "common": len(set(ra) & set(rb)), "only_a": len(set(ra) - set(rb)),
            "only_b": len(set(rb) - set(ra)), "changed": changed, "regressions": len(reg), "notes": notes}


def format_compare(r: dict) -> str:
    lines = [f"{r['family']} seed {r['seed']}: {r['a']} ({r['driver_a']}) → {r['b']} ({r['driver_b']}): "
             f"{len(r['changed'])} of {r['common']} common scenarios changed outcome"
             + (f"; {r['only_a']} only in A, {r['only_b']} only in B" if r["only_a"] or r["only_b"] else "")]
    lines += [f"note: {n}" for n in r["notes"]]
    for c in r["changed"]:
        mark = "  REGRESSION" if c["a"] == "success" and c["b"] == "collision" else ""
        lines.append(f"  #{c['index']:<6d} {c['a']:>13s} → {c['b']:<13s} {' '.join(c['scenario_files'])}{mark}")
    if r["regressions"]:
        lines.append(f"{r['regressions']} success(es) became collision(s)")
    return "\n".join(lines)
