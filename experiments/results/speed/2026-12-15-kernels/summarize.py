import json,statistics as st,sys
rows=[json.loads(l) for l in open(sys.argv[1])]
def med(run,prec,name):
    v=[r['value'] for r in rows if r.get('run')==run and r.get('precision')==prec and r.get('name')==name]
    return (st.median(v),v) if v else (None,v)
def peer(prec,key):
    v=[r[key] for r in rows if r.get('run')=='pytorch' and r.get('precision')==prec and key in r]
    return (st.median(v),v) if v else (None,v)
for r in rows:
    if 'uptime' in r: print(r)
for prec in ['f32','bf16']:
    for n in ['redundant_arm.train_step_ms','redundant_arm.train_gflops','redundant_arm.train_gflops_per_cpu','redundant_arm.train_per_cpu_peak_fraction','redundant_arm.train_peak_fraction','redundant_arm.model_rollout_policy_steps_per_s','redundant_arm.model_rollout_policy_steps_per_cpu_s','redundant_arm.model_rollout_gflops_per_cpu','ball_in_cup.train_step_ms']:
        m,v=med('mbns-speedk',prec,n)
        if m is not None: print(prec,n,round(m,3),[round(x,2) for x in v])
for prec in ['f32','bf16']:
    for k in ['train_step_ms','rollout_policy_steps_per_s']:
        m,v=peer(prec,k); print('pytorch',prec,k,m,v)
