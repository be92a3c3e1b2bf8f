#!/bin/bash
# The GPU call that session 26 prepared and could not run (its device time ran out): how much a skipped and a
# run conditional node cost, then the soil bin's step with the engine of main against the two pending changes,
# each exported with benchmarks/ab_revisions.py. From a checkout of main:
#   git checkout -b ifelse && git am docs/pending/one-conditional-per-plain-step.patch && git checkout main
#   git checkout -b ungated && git am docs/pending/physics-without-a-conditional.patch && git checkout main
#   python3 benchmarks/ab_revisions.py export main ifelse ungated     # -> .ab/main, .ab/ifelse, .ab/ungated
#   cp docs/pending/run_s26b.sh .ab/    # then one run call: carry [".whl/one", ".ab"], the warp prefix, bash .ab/run_s26b.sh
# (and `pytest -m gpu tests/test_advance.py tests/test_bonds.py tests/test_validation.py` on each before it lands)
cd "$(dirname "$0")/.."
export WARP_CACHE_PATH=/tmp/wcache
C=$PWD/.cache/bed
R=/tmp/r; mkdir -p $R
echo "== probe: conditional nodes run and skipped, main's engine $(date -u +%T)"
PYTHONPATH=$PWD/.ab/main:$PYTHONPATH timeout 150 python benchmarks/probe_fixed_costs.py --device cuda:0 --particles 100000 \
  --variants engine plus_10_conditionals plus_10_false_conditionals plus_10_nodes --cache $C \
  --out $R/probe_100k.json > $R/probe_100k.log 2>&1
grep "round" $R/probe_100k.log; cp $R/probe_100k.* $OUT/
ab() {
  n=$1; steps=$2; round=$3
  for v in main ifelse ungated; do
    PYTHONPATH=$PWD/.ab/$v:$PYTHONPATH timeout 60 python benchmarks/probe_fixed_costs.py --device cuda:0 --particles $n \
      --steps $steps --variants engine --rounds 1 --cache $C --out $R/ab_${n}_${v}_$round.json > $R/ab_${n}_${v}_$round.log 2>&1
    echo "$n $v $(grep 'round' $R/ab_${n}_${v}_$round.log | head -1) $(grep -i error $R/ab_${n}_${v}_$round.log | tail -1)"
    cp $R/ab_* $OUT/
  done
}
ab 100000 1000 0
for v in ifelse ungated; do
  echo "== gpu tests, $v $(date -u +%T)"
  PYTHONPATH=$PWD/.ab/$v:$PYTHONPATH timeout 90 python -m pytest -q -m gpu tests/test_advance.py tests/test_bonds.py \
    tests/test_validation.py -p no:cacheprovider > $R/gpu_$v.log 2>&1; tail -2 $R/gpu_$v.log
  cp $R/gpu_$v.log $OUT/
done
ab 100000 1000 1
ab 1000000 500 0
ab 1000000 500 1
echo "== done $(date -u +%T)"
