//! ACT's temporal ensembling (Zhao et al. 2023, as LeRobot's `temporal_ensemble_coeff`):
//! the policy re-plans every step and the executed command is the weighted mean of every
//! prediction made so far for that step, weight `exp(−m·i)` with `i = 0` the oldest, so
//! that older predictions count most for `m > 0`.

use std::collections::VecDeque;

use obstadiff_core::env::Command;

/// Predictions per future step, oldest first, averaged as they come in.
pub struct TemporalEnsemble {
    coeff: f64,
    /// Front = the next step to execute: its running weighted mean and the weight so far.
    pending: VecDeque<(Command, f64, usize)>,
}

impl TemporalEnsemble {
    pub fn new(coeff: f64) -> Self {
        Self {
            coeff,
            pending: VecDeque::new(),
        }
    }

    /// Adds a chunk whose first command is for the next step to execute.
    pub fn add(&mut self, commands: Vec<Command>) {
        for (k, c) in commands.into_iter().enumerate() {
            match self.pending.get_mut(k) {
                Some((mean, total, count)) => {
                    let w = (-self.coeff * *count as f64).exp();
                    *total += w;
                    *mean = blend(mean, &c, w / *total);
                    *count += 1;
                }
                None => self.pending.push_back((c, 1.0, 1)),
            }
        }
    }

    /// The ensembled command of the next step, removed from the queue.
    pub fn pop(&mut self) -> Option<Command> {
        self.pending.pop_front().map(|(c, _, _)| c)
    }
}

/// `a` moved a fraction `t` of the way to `b` (a running weighted mean). A pose blends
/// its position linearly and its rotation by slerp; joints blend linearly. Commands of
/// different kinds never meet: one policy predicts one kind.
fn blend(a: &Command, b: &Command, t: f64) -> Command {
    match (a, b) {
        (Command::Pose(p), Command::Pose(q)) => Command::Pose(p.interpolate(q, t)),
        (Command::Joints(p), Command::Joints(q)) => {
            Command::Joints(p.iter().zip(q).map(|(x, y)| x + (y - x) * t).collect())
        }
        _ => b.clone(),
    }
}

#[cfg(test)]
mod tests {
    use obstadiff_core::Pose;

    use super::*;

    fn x(c: &Command) -> f64 {
        match c {
            Command::Pose(p) => p.position.x,
            Command::Joints(q) => q[0],
        }
    }

    #[test]
    fn each_step_gets_the_exponentially_weighted_mean_of_its_predictions() {
        let m = 0.5;
        let mut e = TemporalEnsemble::new(m);
        let chunk = |v: [f64; 3]| v.map(|x| Command::Pose(Pose::from_position(x, 0.0, 0.0)));
        e.add(chunk([1.0, 2.0, 3.0]).to_vec());
        assert_eq!(x(&e.pop().unwrap()), 1.0);
        e.add(chunk([10.0, 20.0, 30.0]).to_vec());
        // Step 2 predicted 2.0 (oldest, weight 1) then 10.0 (weight e^−m).
        let w = (-m).exp();
        assert!((x(&e.pop().unwrap()) - (2.0 + 10.0 * w) / (1.0 + w)).abs() < 1e-12);
        e.add(vec![Command::Pose(Pose::from_position(100.0, 0.0, 0.0))]);
        let w2 = (-2.0 * m).exp();
        let expect = (3.0 + 20.0 * w + 100.0 * w2) / (1.0 + w + w2);
        assert!((x(&e.pop().unwrap()) - expect).abs() < 1e-9);
        assert_eq!(x(&e.pop().unwrap()), 30.0);
        assert!(e.pop().is_none());
    }

    #[test]
    fn joint_commands_average_per_joint() {
        let mut e = TemporalEnsemble::new(0.0);
        e.add(vec![Command::Joints(vec![0.0, 1.0])]);
        e.add(vec![Command::Joints(vec![2.0, 3.0])]);
        assert_eq!(e.pop(), Some(Command::Joints(vec![1.0, 2.0])));
    }
}
