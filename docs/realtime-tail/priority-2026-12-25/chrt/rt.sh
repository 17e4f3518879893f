#!/bin/bash
# shipped real time under SCHED_FIFO and the default class, by turns (order swapped every seed)
export PYTHONPATH=./src
P=python
B=./benchmarks/realtime_runs.py
i=0
for S in 342 343 344 345 346 347 348 349; do
  if [ $((i % 2)) = 0 ]; then ORDER="normal fifo"; else ORDER="fifo normal"; fi
  for V in $ORDER; do
    if [ $V = fifo ]; then C="chrt -f 50"; else C=""; fi
    $C $P $B --tasks flat,slope --seeds $S --variant $V= --out docs/realtime-tail/priority-2026-12-25/chrt/$V-$S.json > /dev/null 2>&1 || echo FAIL $V $S
    echo "$(date +%T) $S $V"
  done
  i=$((i+1))
done
echo DONE
