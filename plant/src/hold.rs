//! The plant's command hold: what the plant applies at a step whose command did not come (lost,
//! or past its real-time deadline). A pure policy, told what arrived; the node reports what
//! it says as events.
//!
//! The newest command received is held (zero-order hold) while it is at most `hold_steps`
//! old, then the safe command ([`Command::default`]: zero thrust, rudder amidships): the ship
//! slows down and drifts with the current instead of turning on an old order. The newest
//! command may be a late one (a delayed link): under a constant delay of d ≤ `hold_steps`
//! steps the plant applies the commands d steps late.

use protocol::Command;

/// The hold's state (a checkpoint keeps it: [`Hold::state`], [`Hold::restore`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hold {
    hold_steps: u64,
    /// The newest command received, and its step (`None`: none yet).
    last: Command,
    last_step: Option<u64>,
    /// Steps in a row without a fresh command.
    holding: u64,
    /// The safe command is applied.
    safe: bool,
}

/// What a step without its command changed, for the node's events.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Missing {
    /// The first step of a hold: the step of the command held (`None`: no command yet, the
    /// safe command at once).
    pub began: Option<Option<u64>>,
    /// The held command just got older than `hold_steps`: the safe command from now on.
    pub went_safe: bool,
}

/// What became of a command that came after its step (a delayed link).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Late {
    /// Newer than the command held: it is held from now on.
    Held,
    /// Not newer: discarded.
    Discarded,
}

impl Hold {
    /// No command yet; hold a command at most `hold_steps` steps.
    pub fn new(hold_steps: u64) -> Hold {
        Hold {
            hold_steps,
            last: Command::default(),
            last_step: None,
            holding: 0,
            safe: false,
        }
    }

    /// Command `c` of step k came in time and is applied. Returns how many steps in a row
    /// went without one before it (0: none).
    pub fn fresh(&mut self, k: u64, c: Command) -> u64 {
        let held = self.holding;
        self.holding = 0;
        self.safe = false;
        self.last = c;
        self.last_step = Some(k);
        held
    }

    /// Command `c` of step `step` came during a later step.
    pub fn late(&mut self, step: u64, c: Command) -> Late {
        if self.last_step.is_none_or(|j| step > j) {
            self.last = c;
            self.last_step = Some(step);
            Late::Held
        } else {
            Late::Discarded
        }
    }

    /// Step k has no command: the command to apply, and what changed.
    pub fn missing(&mut self, k: u64) -> (Command, Missing) {
        self.holding += 1;
        let age = self.last_step.map(|j| k.saturating_sub(j));
        let safe = age.is_none_or(|a| a > self.hold_steps);
        let note = Missing {
            began: (self.holding == 1).then_some(self.last_step),
            went_safe: safe && !self.safe && self.last_step.is_some(),
        };
        self.safe = safe;
        let command = if safe { Command::default() } else { self.last };
        (command, note)
    }

    /// The steps a command is held.
    pub fn hold_steps(&self) -> u64 {
        self.hold_steps
    }

    /// (newest command, its step, steps in a row without one, safe command applied).
    pub fn state(&self) -> (Command, Option<u64>, u64, bool) {
        (self.last, self.last_step, self.holding, self.safe)
    }

    /// Go on from a [`Hold::state`].
    pub fn restore(&mut self, last: Command, last_step: Option<u64>, holding: u64, safe: bool) {
        self.last = last;
        self.last_step = last_step;
        self.holding = holding;
        self.safe = safe;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn command(thrust: f64) -> Command {
        Command {
            thrust,
            ..Command::default()
        }
    }

    #[test]
    fn holds_the_newest_command_hold_steps_then_the_safe_one() {
        let mut h = Hold::new(3);
        assert_eq!(h.fresh(10, command(5.0)), 0);
        // Steps 11..=13 are at most 3 steps after 10: held; 14 is 4 after: safe.
        let mut applied = Vec::new();
        let mut notes = Vec::new();
        for k in 11..=16 {
            let (c, n) = h.missing(k);
            applied.push(c.thrust);
            notes.push(n);
        }
        assert_eq!(applied, [5.0, 5.0, 5.0, 0.0, 0.0, 0.0]);
        assert_eq!(notes[0].began, Some(Some(10)));
        assert!(notes[1..].iter().all(|n| n.began.is_none()));
        let went: Vec<bool> = notes.iter().map(|n| n.went_safe).collect();
        assert_eq!(went, [false, false, false, true, false, false]);
        assert_eq!(h.missing(17).0, Command::default());
        // A fresh command ends the hold and says how long it lasted.
        assert_eq!(h.fresh(18, command(2.0)), 7);
        assert_eq!(h.state(), (command(2.0), Some(18), 0, false));
        let (c, n) = h.missing(19);
        assert_eq!(
            (c.thrust, n.began, n.went_safe),
            (2.0, Some(Some(18)), false)
        );
    }

    #[test]
    fn without_any_command_the_safe_one_at_once_and_no_went_safe_note() {
        let mut h = Hold::new(20);
        let (c, n) = h.missing(0);
        assert_eq!(c, Command::default());
        assert_eq!(
            n,
            Missing {
                began: Some(None),
                went_safe: false
            }
        );
        let (_, n) = h.missing(1);
        assert_eq!(
            n,
            Missing {
                began: None,
                went_safe: false
            }
        );
    }

    #[test]
    fn a_late_command_newer_than_the_held_one_is_held_older_ones_are_discarded() {
        let mut h = Hold::new(5);
        h.fresh(10, command(1.0));
        h.missing(11);
        h.missing(12);
        // Command 11 comes during step 13: newer than 10, held (its age counts from 11).
        assert_eq!(h.late(11, command(3.0)), Late::Held);
        assert_eq!(h.late(9, command(9.0)), Late::Discarded);
        assert_eq!(h.late(11, command(9.0)), Late::Discarded);
        let (c, _) = h.missing(13);
        assert_eq!(c.thrust, 3.0);
        // 16 is 5 after 11: held; 17 is 6 after: safe.
        assert_eq!(h.missing(16).0.thrust, 3.0);
        let (c, n) = h.missing(17);
        assert_eq!((c, n.went_safe), (Command::default(), true));
        // A late command does not end the hold: the run of steps without one goes on.
        assert_eq!(h.state().2, 5);
    }

    #[test]
    fn under_a_constant_delay_the_commands_apply_d_steps_late() {
        // Every command arrives d = 2 steps after its own step: the plant applies command
        // k − 2 at step k (held late commands), never the safe one.
        let mut h = Hold::new(3);
        h.fresh(0, command(0.0));
        for k in 1..40u64 {
            if k >= 2 {
                let want = if k == 2 { Late::Discarded } else { Late::Held };
                assert_eq!(h.late(k - 2, command((k - 2) as f64)), want, "step {k}");
            }
            let (c, n) = h.missing(k);
            assert_eq!(c.thrust, k.saturating_sub(2) as f64, "step {k}");
            assert!(!n.went_safe);
        }
    }

    #[test]
    fn state_and_restore_round_trip() {
        let mut h = Hold::new(4);
        h.fresh(3, command(7.0));
        for k in 4..10 {
            h.missing(k);
        }
        let (c, s, n, safe) = h.state();
        let mut g = Hold::new(4);
        g.restore(c, s, n, safe);
        assert_eq!(g, h);
        assert_eq!(g.missing(10), h.missing(10));
    }
}
