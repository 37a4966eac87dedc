#!/bin/bash
# Side-by-side rounds on a CPU without bf16 hardware: mbns bench and the PyTorch peer, alternating.
# PyTorch's bf16 is emulated there (~1 s a training step), so it runs in fewer rounds (BF16_ROUNDS).
# B: the mbns binary; PY: a Python with torch, numpy and mujoco; P: the peers' folder.
B=${B:-target/release/mbns}
PY=${PY:-python3}
P=${P:-../shared/peers}
OUT=${OUT:-speed-out}
ROUNDS=${ROUNDS:-5}
BF16_ROUNDS=${BF16_ROUNDS:-2}
mkdir -p $OUT
grep -m1 "model name" /proc/cpuinfo > $OUT/cpu.txt
for r in $(seq 1 $ROUNDS); do
  echo "$(date +%T) round $r load $(cut -d' ' -f1 /proc/loadavg)" >> $OUT/rounds.txt
  $PY $P/torch_ensemble_bench.py 22 20 2 f32 >> $OUT/torch_arm_f32.jsonl
  $PY $P/torch_ensemble_bench.py 6 3 2 f32 >> $OUT/torch_bic_f32.jsonl
  $B bench train --json -q --precision f32 >> $OUT/train_f32.jsonl
  $B bench rollout --json -q --precision f32 >> $OUT/rollout_f32.jsonl
  $B bench train --json -q --precision bf16 >> $OUT/train_bf16.jsonl
  $B bench rollout --json -q --precision bf16 >> $OUT/rollout_bf16.jsonl
  if [ $r -le $BF16_ROUNDS ]; then
    $PY $P/torch_ensemble_bench.py 22 20 2 bf16 >> $OUT/torch_arm_bf16.jsonl
    $PY $P/torch_ensemble_bench.py 6 3 2 bf16 >> $OUT/torch_bic_bf16.jsonl
  fi
done
$B bench peak --json -q >> $OUT/peak.jsonl
for r in 1 2 3; do
  $B bench env --json -q >> $OUT/env.jsonl
  $PY $P/mujoco_bic_bench.py >> $OUT/mujoco.jsonl
done
$B bench ns --json -q >> $OUT/ns.jsonl
echo "$(date +%T) end load $(cut -d' ' -f1 /proc/loadavg)" >> $OUT/rounds.txt
