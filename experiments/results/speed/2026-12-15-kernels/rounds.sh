#!/bin/bash
# Interleaved rounds: mbns (this branch), PyTorch peer.
cd /work/wt-kernels
OUT=experiments/results/speed/2026-12-15-kernels/rounds.jsonl
: > $OUT
tag() { sed "s/^{/{\"round\":$1,\"run\":\"$2\",\"precision\":\"$3\",/" >> $OUT; }
for r in 1 2 3; do
  echo "{\"round\":$r,\"uptime\":\"$(uptime | sed 's/.*load/load/')\",\"date\":\"$(date -u +%H:%M:%S)\"}" >> $OUT
  nice -n 5 /tmp/mbns_new bench train --json --precision bf16 --repeats 5 | tag $r mbns-speedk bf16
  nice -n 5 /work/wt-kernels/.venv-torch/bin/python /work/shared/peers/torch_ensemble_bench.py 22 20 2 f32 | tag $r pytorch f32
  nice -n 5 /work/wt-kernels/.venv-torch/bin/python /work/shared/peers/torch_ensemble_bench.py 22 20 2 bf16 | tag $r pytorch bf16
  nice -n 5 /tmp/mbns_new bench train --json --precision f32 --repeats 5 | tag $r mbns-speedk f32
  nice -n 5 /tmp/mbns_new bench rollout --json --precision bf16 --repeats 5 | tag $r mbns-speedk bf16
  nice -n 5 /tmp/mbns_new bench rollout --json --precision f32 --repeats 5 | tag $r mbns-speedk f32
done
echo "{\"end\":\"$(date -u +%H:%M:%S)\",\"uptime\":\"$(uptime | sed 's/.*load/load/')\"}" >> $OUT
