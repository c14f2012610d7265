// Delay compensation and action conventions (chunk.h).
#include <gtest/gtest.h>

#include "lewam/control/chunk.h"

using namespace lewam;
using namespace lewam::control;

constexpr int64_t P = 33'333'333;

TEST(ActionIndex, RoundsToTheNearestActionTime) {
  const int64_t t_obs = 1'000'000'000;
  EXPECT_EQ(action_index_for(t_obs, t_obs, P), 0);
  EXPECT_EQ(action_index_for(t_obs, t_obs + P / 2 - 1, P), 0);
  EXPECT_EQ(action_index_for(t_obs, t_obs + P / 2 + 1, P), 1);
  EXPECT_EQ(action_index_for(t_obs, t_obs + 5 * P, P), 5);
  EXPECT_EQ(action_index_for(t_obs, t_obs + 5 * P + P / 3, P), 5);
  EXPECT_EQ(action_index_for(t_obs, t_obs - P, P), -1);
  EXPECT_EQ(action_index_for(t_obs, t_obs - P / 3, P), 0);
}

TEST(ActionIndex, LatencySkipsThePastActions) {
  // A chunk observed 310 ms before the tick that first sees it: actions 0..8 are in the past, 9 is due.
  const int64_t t_obs = 5'000'000'000;
  EXPECT_EQ(action_index_for(t_obs, t_obs + 310'000'000, P), 9);
  Chunk c;
  c.t_obs_ns = t_obs;
  c.execute_steps = 24;
  // The chunk covers ticks up to t_obs + 23.5 periods.
  EXPECT_EQ(action_index_for(t_obs, chunk_end_ns(c, P) - 1, P), 23);
  EXPECT_EQ(action_index_for(t_obs, chunk_end_ns(c, P), P), 24);
}

TEST(ActionToTarget, AbsoluteAndDeltaConventions) {
  Chunk c;
  c.horizon = 2;
  c.execute_steps = 2;
  for (int i = 0; i < 14; ++i) {
    c.actions[static_cast<size_t>(i)] = 0.1f * static_cast<float>(i);
    c.obs_state[static_cast<size_t>(i)] = 1.0;
  }
  c.mode = ActionMode::absolute_joints;
  hal::DualVector a = action_to_target(c, 0, 0.5);
  EXPECT_NEAR(a[0], 0.0, 1e-7);
  EXPECT_NEAR(a[5], 0.5, 1e-6);
  EXPECT_NEAR(a[6], 0.6 * 0.5, 1e-6);   // left gripper scaled
  EXPECT_NEAR(a[13], 1.3 * 0.5, 1e-6);  // right gripper scaled
  EXPECT_NEAR(a[12], 1.2, 1e-6);
  c.mode = ActionMode::delta_joints;
  hal::DualVector d = action_to_target(c, 0, 0.5);
  EXPECT_NEAR(d[5], 1.5, 1e-6);         // state at observation + delta
  EXPECT_NEAR(d[6], 1.0 + 0.3, 1e-6);   // gripper: state (m) + scaled delta
}
