//! Stall detection. A process does not only die: it can stand still (SIGSTOP, a stuck driver
//! call, a suspended laptop) and then carry on as if nothing happened, with a state machine
//! that still believes what it believed before. Every process of the control path watches the
//! frames it consumes, and says so when it wakes to a jump of more frames than the rig file's
//! stall limit (`safety.max_consecutive_deadline_misses`): the supervisor then disarms and
//! waits for `rig arm` (docs/FAULTS.md "Stalls").

/// Watches the sequence numbers of the frames one process consumes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SeqJump {
    limit: u64,
    last: u64,
}

impl SeqJump {
    /// `limit_frames`: the most frames a jump may skip without counting as a stall (≥ 1).
    pub const fn new(limit_frames: u32) -> Self {
        Self {
            limit: if limit_frames == 0 {
                1
            } else {
                limit_frames as u64
            },
            last: 0,
        }
    }

    /// The next consumed frame's `seq`. `first`: a new numbering starts here (rig-io restarted
    /// or the link came back), so nothing was skipped. Returns the number of frames skipped
    /// when that is more than the limit.
    pub fn on_seq(&mut self, seq: u64, first: bool) -> Option<u64> {
        let last = core::mem::replace(&mut self.last, seq);
        if first || last == 0 || seq <= last {
            // A new numbering (or the same frame again): no jump to judge.
            return None;
        }
        let skipped = seq - last - 1;
        (skipped > self.limit).then_some(skipped)
    }

    /// The last seq seen (0: none).
    pub fn last(&self) -> u64 {
        self.last
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_jump_beyond_the_limit_is_a_stall() {
        let mut j = SeqJump::new(5);
        assert_eq!(j.on_seq(1, true), None);
        assert_eq!(j.on_seq(2, false), None);
        // 3..=7 skipped: five frames, at the limit.
        assert_eq!(j.on_seq(8, false), None);
        // 9..=14 skipped: six.
        assert_eq!(j.on_seq(15, false), Some(6));
        assert_eq!(j.last(), 15);
    }

    #[test]
    fn a_new_numbering_is_not_a_stall() {
        let mut j = SeqJump::new(2);
        assert_eq!(j.on_seq(100, false), None, "nothing seen before");
        assert_eq!(j.on_seq(1, false), None, "rig-io restarted: back to 1");
        assert_eq!(j.on_seq(500, true), None, "flagged first frame");
        assert_eq!(j.on_seq(500, false), None, "same frame again");
        assert_eq!(j.on_seq(504, false), Some(3));
    }
}
