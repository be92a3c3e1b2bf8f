#!/bin/bash
# The GPU call that sessions 26 and 27 prepared and could not run (no machine came): the soil bin's step with the
# engine of main against the two pending changes at 100 k (the decision), their GPU tests, how much a skipped and
# a run conditional node cost, then 1 M; each engine exported with benchmarks/ab_revisions.py. The first round's
# limit covers compiling each engine's kernels. From a checkout of main:
#   git checkout -b ifelse && git am docs/pending/one-conditional-per-plain-step.patch && git checkout main
#   git checkout -b ungated && git am docs/pending/physics-without-a-conditional.patch && git checkout main
#   python3 benchmarks/ab_revisions.py export main ifelse ungated     # -> .ab/main, .ab/ifelse, .ab/ungated
#   cp docs/pending/run_s27.sh .ab/    # then one run call: carry [".whl/one", ".ab"], the warp prefix, bash .ab/run_s27.sh
# (and `pytest -m gpu tests/test_advance.py tests/test_bonds.py tests/test_validation.py` on each before it lands)
cd "$(dirname "$0")/.."
export WARP_CACHE_PATH=/tmp/wcache
C=$PWD/.cache/bed
R=/tmp/r; mkdir -p $R
nvidia-smi --query-gpu=name --format=csv,noheader
ab() {
  n=$1; steps=$2; round=$3; lim=$4
  for v in main ifelse ungated; do
    PYTHONPATH=$PWD/.ab/$v:$PYTHONPATH timeout $lim python benchmarks/probe_fixed_costs.py --device cuda:0 --particles $n \
      --steps $steps --variants engine --rounds 1 --cache $C --out $R/ab_${n}_${v}_$round.json > $R/ab_${n}_${v}_$round.log 2>&1
    echo "$(date -u +%T) $n $v $(grep 'round' $R/ab_${n}_${v}_$round.log | head -1) $(grep -i error $R/ab_${n}_${v}_$round.log | tail -1)"
    cp $R/ab_* $OUT/
  done
}
ab 100000 1000 0 200
for v in ungated ifelse; do
  echo "== gpu tests, $v $(date -u +%T)"
  PYTHONPATH=$PWD/.ab/$v:$PYTHONPATH timeout 120 python -m pytest -q -m gpu tests/test_advance.py tests/test_bonds.py \
    tests/test_validation.py -p no:cacheprovider > $R/gpu_$v.log 2>&1; tail -2 $R/gpu_$v.log
  cp $R/gpu_$v.log $OUT/
done
ab 100000 1000 1 60
echo "== probe: conditional nodes run and skipped, main's engine $(date -u +%T)"
PYTHONPATH=$PWD/.ab/main:$PYTHONPATH timeout 100 python benchmarks/probe_fixed_costs.py --device cuda:0 --particles 100000 \
  --variants engine plus_10_conditionals plus_10_false_conditionals --cache $C \
  --out $R/probe_100k.json > $R/probe_100k.log 2>&1
grep "round" $R/probe_100k.log; cp $R/probe_100k.* $OUT/
ab 1000000 500 0 120
ab 100000 1000 2 60
ab 1000000 500 1 60
echo "== done $(date -u +%T)"
