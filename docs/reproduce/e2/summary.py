"""E2 from the reproduce cache: per method, points done, mean reward, falls; the
proposed value against MPC H = 80 point by point."""
import collections, json, sys
from pathlib import Path
from gcmpc.experiments import e3, reproduce as rp
from gcmpc.experiments.cache import EpisodeCache

out = Path(sys.argv[2] if len(sys.argv) > 2 else "runs/reproduce-e2")
ctx = rp._Context(vals=rp.resolve_values({}), budget=rp.FULL, seed=0, out=out, retrain=False,
                  e3_model_dt=e3.MODEL_DT)
sec = rp.SECTION_KINDS["e2"].plan("e2", ctx)
cache = EpisodeCache(out / "episodes")
by = collections.defaultdict(dict)
for spec, point in sec.items:
    name = "proposed H=46" if spec.value_path else f"MPC H={spec.controller.horizon}"
    r = cache.get((spec, point))
    if r is not None:
        by[name][(r["v"], r["w"], r["alpha_deg"])] = r
rows = []
for name, rs in by.items():
    rew = [r["reward"] for r in rs.values()]
    rows.append({"method": name, "points": len(rs), "mean_reward": sum(rew) / len(rew),
                 "falls": sum(r["fell"] for r in rs.values())})
p, m = by["proposed H=46"], by.get("MPC H=80", {})
common = sorted(set(p) & set(m))
better = sum(p[k]["reward"] >= m[k]["reward"] for k in common)
doc = {"methods": rows, "proposed_vs_h80": {"points": len(common), "proposed_better_or_equal": better}}
json.dump(doc, open(sys.argv[1], "w"), indent=2)
for r in rows:
    print(f"| {r['method']} | {r['points']}/100 | {r['mean_reward']:.1f} | {r['falls']}/{r['points']} |")
print("proposed >= H80 at", better, "of", len(common))
