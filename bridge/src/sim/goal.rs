//! The goal-seeking grasp of `handful bridge sim --goal K`: at each
//! `closed` phase the decision estimate says how many objects the lift
//! would take; with K the hand lifts, with more it opens and grasps again
//! shallower, with fewer deeper, by a fixed step, at most a few times
//! before it lifts anyway. The policy only chooses depths: the estimate
//! comes from whoever watches the trial (the live estimator's decision).

/// Depth change per re-grasp, m, by default.
pub const DEFAULT_REGRASP_STEP: f64 = 0.02;
/// Re-grasps per trial at most, by default.
pub const DEFAULT_MAX_REGRASPS: u32 = 3;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GoalError {
    #[error("goal {0}: give 1 to 4 objects")]
    Goal(u32),
    #[error("re-grasp step {0}: give a depth change in (0, 0.2) m")]
    Step(f64),
}

/// Where the next grasp of a trial goes, from the decisions so far.
#[derive(Clone, Debug, PartialEq)]
pub struct GoalPolicy {
    pub goal: u32,
    /// Depth change per re-grasp, m.
    pub step: f64,
    pub max_regrasps: u32,
    /// The present grasp's depth offset from the planned one, m (negative:
    /// shallower).
    offset: f64,
}

impl GoalPolicy {
    pub fn new(goal: u32, step: f64, max_regrasps: u32) -> Result<Self, GoalError> {
        if !(1..=4).contains(&goal) {
            return Err(GoalError::Goal(goal));
        }
        // A step of 0.2 m or more would leave the bin; NaN is refused too.
        if !(step > 0.0 && step < 0.2) {
            return Err(GoalError::Step(step));
        }
        Ok(GoalPolicy {
            goal,
            step,
            max_regrasps,
            offset: 0.0,
        })
    }

    /// At the `closed` phase of grasp `attempt` (0: the first) of a trial,
    /// with `count` the decision estimate (None: none came): the depth
    /// offset to grasp again at, or None to lift.
    pub fn next(&mut self, attempt: u32, count: Option<u32>) -> Option<f64> {
        if attempt == 0 {
            self.offset = 0.0;
        }
        let count = count?;
        if count == self.goal || attempt >= self.max_regrasps {
            return None;
        }
        // Expecting more than the goal: grasp shallower.
        self.offset += if count > self.goal {
            -self.step
        } else {
            self.step
        };
        Some(self.offset)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_goal_lifts_at_once_and_more_or_fewer_move_the_grasp() {
        let mut p = GoalPolicy::new(2, 0.02, 3).unwrap();
        assert_eq!(p.next(0, Some(2)), None);
        // Too many: shallower, step by step.
        assert_eq!(p.next(0, Some(4)), Some(-0.02));
        assert_eq!(p.next(1, Some(3)), Some(-0.04));
        assert_eq!(p.next(2, Some(2)), None);
        // A new trial starts from the planned depth; too few: deeper.
        assert_eq!(p.next(0, Some(0)), Some(0.02));
        assert_eq!(p.next(1, Some(4)), Some(0.0));
    }

    #[test]
    fn it_lifts_after_the_last_regrasp_or_without_a_decision() {
        let mut p = GoalPolicy::new(1, 0.01, 2).unwrap();
        assert_eq!(p.next(0, Some(3)), Some(-0.01));
        assert_eq!(p.next(1, Some(3)), Some(-0.02));
        assert_eq!(p.next(2, Some(3)), None);
        assert_eq!(p.next(0, None), None);
        let mut never = GoalPolicy::new(1, 0.01, 0).unwrap();
        assert_eq!(never.next(0, Some(3)), None);
    }

    #[test]
    fn goals_and_steps_out_of_range_are_refused() {
        assert_eq!(GoalPolicy::new(0, 0.02, 3), Err(GoalError::Goal(0)));
        assert_eq!(GoalPolicy::new(5, 0.02, 3), Err(GoalError::Goal(5)));
        assert_eq!(GoalPolicy::new(2, 0.0, 3), Err(GoalError::Step(0.0)));
        assert_eq!(GoalPolicy::new(2, 0.2, 3), Err(GoalError::Step(0.2)));
        assert!(GoalPolicy::new(2, f64::NAN, 3).is_err());
        assert!(GoalPolicy::new(4, 0.19, 3).is_ok());
    }
}
