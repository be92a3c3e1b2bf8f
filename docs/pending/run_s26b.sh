#!/bin/bash
# session 26, second call (not run: the device time ran out): one conditional node per plain step (the
# worktree) against three (the engine of main, exported to .ab/HEAD). To run it from a checkout of main:
#   python3 benchmarks/ab_revisions.py export HEAD      # main's engine -> .ab/HEAD
#   git am docs/pending/one-conditional-per-plain-step.patch
#   cp docs/pending/run_s26b.sh .ab/ && carry [".whl/one", ".ab"], command: <the warp prefix>; bash .ab/run_s26b.sh
cd "$(dirname "$0")/.."
export WARP_CACHE_PATH=/tmp/wcache
C=$PWD/.cache/bed
R=/tmp/r; mkdir -p $R
ab() {
  n=$1; steps=$2; round=$3
  for v in old new; do
    P=$PYTHONPATH; [ $v = old ] && P=$PWD/.ab/HEAD:$PYTHONPATH
    PYTHONPATH=$P timeout 60 python benchmarks/probe_fixed_costs.py --device cuda:0 --particles $n --steps $steps \
      --variants engine --rounds 1 --cache $C --out $R/ab_${n}_${v}_$round.json > $R/ab_${n}_${v}_$round.log 2>&1
    echo "$n $v $(grep 'round' $R/ab_${n}_${v}_$round.log | head -1) $(grep -i error $R/ab_${n}_${v}_$round.log | tail -1)"
    cp $R/ab_* $OUT/
  done
}
echo "== probe: conditional nodes run and skipped, main's engine $(date -u +%T)"
PYTHONPATH=$PWD/.ab/HEAD:$PYTHONPATH timeout 150 python benchmarks/probe_fixed_costs.py --device cuda:0 --particles 100000 \
  --variants engine plus_10_conditionals plus_10_false_conditionals plus_10_nodes --cache $C \
  --out $R/probe_100k.json > $R/probe_100k.log 2>&1
grep "round" $R/probe_100k.log; cp $R/probe_100k.* $OUT/
ab 100000 1000 0
echo "== gpu tests $(date -u +%T)"
timeout 70 python -m pytest -q -m gpu tests/test_advance.py -p no:cacheprovider > $R/gpu_advance.log 2>&1; tail -2 $R/gpu_advance.log
cp $R/gpu_advance.log $OUT/
ab 100000 1000 1
ab 1000000 500 0
ab 1000000 500 1
echo "== done $(date -u +%T)"
