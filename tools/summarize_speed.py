#!/usr/bin/env python3
"""Medians and same-round ratios of a side-by-side speed run (mbns bench against the PyTorch peer).

    python3 tools/summarize_speed.py experiments/results/speed/2026-12-15-pm

Reads the folder written by its commands.sh: train_/rollout_{f32,bf16}.jsonl from `mbns bench
--json`, torch_{arm,bic}_{f32,bf16}.jsonl from `torch_ensemble_bench.py`, one line per round, and
prints per precision and environment the medians and the ratio of each round (mbns against the
peer run in the same round), then their median.
"""
import json,sys,statistics as st,glob,os
d=sys.argv[1]
def vals(f,name):
    out=[]
    for l in open(os.path.join(d,f)):
        j=json.loads(l)
        if j.get('name')==name: out.append(j['value'])
    return out
def peer(f,key):
    return [json.loads(l)[key] for l in open(os.path.join(d,f))]
med=st.median
res={}
for prec in ['f32','bf16']:
    for env,tf in [('redundant_arm','torch_arm'),('ball_in_cup','torch_bic')]:
        t=vals(f'train_{prec}.jsonl',f'{env}.train_step_ms'); g=vals(f'train_{prec}.jsonl',f'{env}.train_gflops'); pf=vals(f'train_{prec}.jsonl',f'{env}.train_peak_fraction')
        r=vals(f'rollout_{prec}.jsonl',f'{env}.model_rollout_policy_steps_per_s')
        tf32=peer(f'{tf}_f32.jsonl','train_step_ms'); tb=peer(f'{tf}_bf16.jsonl','train_step_ms')
        rf32=peer(f'{tf}_f32.jsonl','rollout_policy_steps_per_s'); rb=peer(f'{tf}_bf16.jsonl','rollout_policy_steps_per_s')
        # per-round ratios
        rt=[a/b for a,b in zip(tf32,t)]; rtb=[a/b for a,b in zip(tb,t)]
        rr=[b/a for a,b in zip(rf32,r)]; rrb=[b/a for a,b in zip(rb,r)]
        rp=vals(f'rollout_{prec}.jsonl',f'{env}.model_rollout_peak_fraction')
        print(f"{prec} {env}: train {med(t):.2f} ms ({med(g):.0f} GFLOP/s, peak frac {med(pf):.2f}) torch f32 {med(tf32):.2f} bf16 {med(tb):.2f} | ratio vs torch f32 median {med(rt):.2f} (rounds {' '.join('%.2f'%x for x in rt)}) vs torch bf16 {med(rtb):.2f}")
        print(f"   rollouts {med(r)/1e3:.0f} k (peak frac {med(rp):.2f}) torch f32 {med(rf32)/1e3:.0f} k bf16 {med(rb)/1e3:.0f} k | ratio vs f32 {med(rr):.2f} (rounds {' '.join('%.2f'%x for x in rr)}) vs bf16 {med(rrb):.2f}")
