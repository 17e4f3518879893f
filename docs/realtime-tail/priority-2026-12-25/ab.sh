#!/bin/bash
# the SH-5ms bench with and without SCHED_FIFO, alternated
G=gcmpc
for R in 1 2 3; do
  for V in normal fifo; do
    if [ $V = fifo ]; then P="chrt -f 50"; else P=""; fi
    $P $G bench mppi --settings SH-5ms --cycles 500 --fixed-work --no-progress --json > docs/realtime-tail/priority-2026-12-25/$V-$R.json 2>/dev/null
    python3 -c "
import json; d=json.load(open('docs/realtime-tail/priority-2026-12-25/$V-$R.json')); r=d['results'][0] if 'results' in d else d[0]
print('$V $R', {k: round(r[k],3) for k in ('p50_ms','p99_ms','fixed_work_p50_ms','fixed_work_p99_ms','fixed_work_p99_over_p50','speed_adjusted_p99_over_p50') if k in r})" 2>&1 | tail -1
  done
done
