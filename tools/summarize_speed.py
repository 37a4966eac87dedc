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

# gemm_shapes.txt (optional): runs of `cargo test --release --lib kernels::bf16::speed -- --ignored
# --nocapture` with `mbns bench peak` before each. Per run: the f32 matmuls of one training step
# (per member, batch 512) and of one rollout step (200 rows, the mean head) summed, as a fraction
# of the single-thread FMA peak of that run: what a whole step could reach with nothing but its
# matmuls and perfect scaling over threads.
gs=os.path.join(d,'gemm_shapes.txt')
if os.path.exists(gs):
    import re
    runs=[]
    for line in open(gs):
        if line.startswith('# run'):
            runs.append({'name':line.strip()[2:],'t':{},'peak':None})
        elif 'peak.f32_' in line and '1t_gflops_best' in line and runs:
            runs[-1]['peak']=float(line.split()[1])
        m=re.match(r'f32 (\d+)x(\d+)x(\d+) bias=(\w+) at=(\w+): ([\d.]+) us',line)
        if m and runs:
            r,c,k,b,a,us=m.groups()
            runs[-1]['t'][(int(r),int(c),int(k),b=='true',a=='true')]=float(us)
    steps={
        'train arm':[(512,500,42,True,False),(512,500,500,True,False),(512,44,500,False,False),(500,44,512,False,True),(512,500,44,False,False),(500,500,512,False,True),(512,500,500,False,False),(42,500,512,False,True)],
        'train ball_in_cup':[(512,500,9,True,False),(512,500,500,True,False),(512,12,500,False,False),(500,12,512,False,True),(512,500,12,False,False),(500,500,512,False,True),(512,500,500,False,False),(9,500,512,False,True)],
        'rollout arm':[(200,500,42,True,False),(200,500,500,True,False),(200,22,500,False,False)],
    }
    for run in runs:
        for name,shapes in steps.items():
            if all(s in run['t'] for s in shapes) and run['peak']:
                us=sum(run['t'][s] for s in shapes); fl=sum(2*r*c*k for r,c,k,_,_ in shapes)
                g=fl/us/1e3
                print(f"{run['name']}: {name}: matmuls {us/1e3:.2f} ms per member, {g:.1f} GFLOP/s = {g/run['peak']:.3f} of the 1-thread peak {run['peak']}")
