#!/bin/bash
# The SH-5ms and SH-5ms-field bench with the rollout pool's threads pinned (the
# default) and left to the OS, by turns, three times each; run from the repo root.
for i in 1 2 3; do
  for v in pin no-pin; do
    gcmpc bench mppi --settings SH-5ms,SH-5ms-field --cycles 500 --fixed-work \
        --no-progress --json --$v-threads > docs/realtime-pin/bench/$v-$i.json
  done
done
