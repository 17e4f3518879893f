#!/bin/bash
# issue 12: the 150-episode heading-noyaw value, with and without the support guard
cd /work/main
B=.venv/bin
V=runs/slope-heading-noyaw-dr/value.npz
O=runs/ablate/eval3
mkdir -p $O
$B/python benchmarks/slope_headings.py --value $V --seeds 3 --support-z 4 --json > $O/headings-z4.json 2> $O/headings-z4.err
for s in 0 1 2 3 4 5 6 7 8 9; do
  $B/gcmpc track --task slope --seed $s --value $V --support-z 4 --no-video --json --out $O/track-slope-z4-$s > $O/track-slope-z4-$s.json 2>/dev/null
done
for s in 0 1 2 3 4; do
  $B/gcmpc track --task ramps --seed $s --value $V --support-z 4 --no-video --json --out $O/track-ramps-z4-$s > $O/track-ramps-z4-$s.json 2>/dev/null
done
date > $O/end-z4.txt
$B/python benchmarks/slope_headings.py --value $V --seeds 3 --support-z 0 --json > $O/headings-z0.json 2> $O/headings-z0.err
date > $O/end.txt
