#!/usr/bin/env bash
# Re-make the sample renders of this folder from the shipped policies (assets/policies):
#   MUJOCO_GL=egl bash renders/make_samples.sh
# Each command plays episodes on the default sampled layouts (seed 0) until one ends with the
# named outcome, then writes the video and the still of its final frame.
set -euo pipefail
cd "$(dirname "$0")"
A=shipped:stage3_transfer_attacker
D=shipped:stage2_defender
uavmj render --stage stage1 --attacker shipped:stage1_attacker --only-outcome target_reached \
  --size 320x240 --out stage1_success.gif --still stage1_success.png --quiet
uavmj render --stage stage2 --attacker shipped:stage1_attacker --defender "$D" \
  --only-outcome intercepted --out stage2_intercepted.mp4 --still stage2_intercepted.png --quiet
uavmj render --stage stage3 --attacker "$A" --defender "$D" \
  --only-outcome attacker_passed_defender \
  --out stage3_attacker_wins.mp4 --still stage3_attacker_wins.png --quiet
uavmj render --stage duel --attacker shipped:maddpg_attacker --defender shipped:maddpg_defender \
  --camera chase:attacker --out duel_chase.mp4 --still duel.png --quiet
uavmj render --stage stage3 --set defender.count=3 --attacker "$A" --defender "$D" \
  --only-outcome intercepted --out three_defenders_intercepted.mp4 \
  --still three_defenders_intercepted.png --quiet
# A defender team trained as a team (shared-parameter DDPG, 3 defenders) against its seed's
# stage-3 attacker: seed 2 of the kept k6 curriculum and its team run (results/runs/)
uavmj render --stage stage3 --set defender.count=3 \
  --attacker ../results/runs/k6/seed_2/stage3_transfer/policy.pt \
  --defender ../results/runs/team6/seed_2/team3_shared/policy.pt \
  --only-outcome intercepted --out three_defenders_team_intercepted.mp4 \
  --still three_defenders_team_intercepted.png --quiet
