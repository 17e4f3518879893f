"""Run E2's MPC H = 80 episodes into the reproduce cache of runs/reproduce-e2."""
from pathlib import Path
from gcmpc.executor import LocalExecutor
from gcmpc.experiments import reproduce as rp
from gcmpc.experiments.cache import EpisodeCache



def main():
    out = Path("runs/reproduce-e2")
    ctx = rp._Context(vals=rp.resolve_values({}), budget=rp.FULL, seed=0, out=out, retrain=False)
    sec = rp.SECTION_KINDS["e2"].plan("e2", ctx)
    cache = EpisodeCache(out / "episodes")
    todo = [it for it in sec.items if it[0].controller.horizon == 80 and cache.get(it) is None]
    print(len(todo), "to run", flush=True)
    done = [0]
    def on_result(j, r):
        cache.put(todo[j], r)
        done[0] += 1
        if done[0] % 5 == 0:
            print(done[0], flush=True)
    with LocalExecutor(2) as ex:
        ex.map(rp.run_item, todo, on_result=on_result)
    print("done", flush=True)


if __name__ == "__main__":
    main()
