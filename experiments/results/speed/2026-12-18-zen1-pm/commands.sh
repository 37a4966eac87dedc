# The same script as ../2026-12-18-zen1/commands.sh, run at 12:52-13:04 with the binary of this
# commit (rollouts in 8-row feature-major blocks on AVX2):
#   B=target/release/mbns PY=<venv with torch 2.15.0 + mujoco 4.0.1> P=../shared/peers OUT=experiments/results/speed/2026-12-18-zen1-pm \
#     bash experiments/results/speed/2026-12-18-zen1/commands.sh
