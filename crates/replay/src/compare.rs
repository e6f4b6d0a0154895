//! Recorded against replayed, per topic: identical to the bit, or where and by how much not.

use rig_bus::msg::*;
use rig_record::schema::{Logged, Visitor};

/// The fields of one message, flattened (`stamp.seq`, `theta`, `signals[2]`, …).
#[derive(Default)]
struct Fields {
    prefix: Vec<String>,
    nums: Vec<(String, f64, u64)>,
    texts: Vec<(String, String)>,
}

impl Fields {
    fn of<T: Logged>(m: &T) -> Self {
        let mut f = Fields::default();
        m.visit(&mut f);
        f
    }
    fn name(&self, n: &str) -> String {
        if self.prefix.is_empty() {
            n.to_string()
        } else {
            format!("{}.{n}", self.prefix.join("."))
        }
    }
}

impl Visitor for Fields {
    fn u64(&mut self, name: &str, _: &str, v: u64) {
        self.nums.push((self.name(name), v as f64, v));
    }
    fn i64(&mut self, name: &str, _: &str, v: i64) {
        self.nums.push((self.name(name), v as f64, v as u64));
    }
    fn f64(&mut self, name: &str, _: &str, v: f64) {
        self.nums.push((self.name(name), v, v.to_bits()));
    }
    fn str(&mut self, name: &str, _: &str, v: &str) {
        self.texts.push((self.name(name), v.to_string()));
    }
    fn f64s(&mut self, name: &str, _: &str, v: &[f64]) {
        for (i, x) in v.iter().enumerate() {
            self.nums
                .push((self.name(&format!("{name}[{i}]")), *x, x.to_bits()));
        }
    }
    fn begin(&mut self, name: &str, _: &str) {
        self.prefix.push(name.to_string());
    }
    fn end(&mut self) {
        self.prefix.pop();
    }
}

/// NaN equals NaN here (an estimator that gives no acceleration gives NaN both times).
fn same_bits(a: u64, b: u64) -> bool {
    a == b || (f64::from_bits(a).is_nan() && f64::from_bits(b).is_nan())
}

/// How one topic compares.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TopicDiff {
    pub topic: &'static str,
    /// Messages compared (present in both).
    pub compared: u64,
    /// Of those, how many differ in any field.
    pub differing: u64,
    /// Recorded messages the replay did not produce, and the other way round.
    pub missing: u64,
    pub extra: u64,
    /// The first frame (seq) that differs, and at which time since the log's first frame, s.
    pub first: Option<(u64, f64, String)>,
    /// The largest difference in one number: (field, |recorded − replayed|).
    pub largest: Option<(String, f64)>,
}

impl TopicDiff {
    pub fn identical(&self) -> bool {
        self.differing == 0 && self.missing == 0 && self.extra == 0
    }
}

/// Compares two messages field by field: (the first differing field, the largest numeric
/// difference) — None when identical.
fn diff_one<T: Logged>(a: &T, b: &T) -> Option<(String, Option<(String, f64)>)> {
    let (fa, fb) = (Fields::of(a), Fields::of(b));
    let mut first = None;
    let mut largest: Option<(String, f64)> = None;
    for ((name, va, ba), (_, vb, bb)) in fa.nums.iter().zip(&fb.nums) {
        if same_bits(*ba, *bb) {
            continue;
        }
        first.get_or_insert_with(|| name.clone());
        let d = (va - vb).abs();
        if largest.as_ref().is_none_or(|(_, l)| d > *l || l.is_nan()) {
            largest = Some((name.clone(), d));
        }
    }
    for ((name, ta), (_, tb)) in fa.texts.iter().zip(&fb.texts) {
        if ta != tb {
            first.get_or_insert_with(|| name.clone());
        }
    }
    first.map(|f| (f, largest))
}

/// Compares per-frame messages (keyed by their stamp) of one topic.
pub fn per_frame<T: Logged + Copy>(
    topic: &'static str,
    recorded: &[T],
    replayed: &[T],
    stamp: impl Fn(&T) -> Stamp,
    time_of: &dyn Fn(&Stamp) -> f64,
) -> TopicDiff {
    use std::collections::HashMap;
    let mut d = TopicDiff {
        topic,
        ..Default::default()
    };
    let mut by: HashMap<Stamp, &T> = HashMap::with_capacity(replayed.len());
    for m in replayed {
        by.entry(stamp(m)).or_insert(m);
    }
    let mut matched = 0u64;
    let mut seen = std::collections::HashSet::with_capacity(recorded.len());
    for r in recorded {
        let s = stamp(r);
        if !seen.insert(s) {
            continue;
        }
        let Some(p) = by.get(&s) else {
            d.missing += 1;
            continue;
        };
        matched += 1;
        d.compared += 1;
        if let Some((field, largest)) = diff_one(r, *p) {
            d.differing += 1;
            if d.first.is_none() {
                d.first = Some((s.seq, time_of(&s), field));
            }
            if let Some((f, v)) = largest {
                if d.largest.as_ref().is_none_or(|(_, l)| v > *l) {
                    d.largest = Some((f, v));
                }
            }
        }
    }
    d.extra = (by.len() as u64).saturating_sub(matched);
    d
}

/// What is compared of a safety event: transition, reason, refusal, request and frame.
fn safety_key(e: &SafetyEvent) -> (u64, u64, u8, u8, u8, u8) {
    (e.stamp.seq, e.request_id, e.from, e.to, e.reason, e.refused)
}

/// Compares the safety events in order. Their times and the texts of their details come from
/// the supervisor's clock at each wake-up and quote ages measured on it: what is compared is
/// the transition, reason, refusal, request and frame of each. The first event where the two
/// sequences part is the first difference; missing and extra events are counted as sets.
pub fn safety(
    recorded: &[SafetyEvent],
    replayed: &[SafetyEvent],
    time_of: &dyn Fn(&Stamp) -> f64,
) -> TopicDiff {
    let mut d = TopicDiff {
        topic: "safety",
        ..Default::default()
    };
    let rk: Vec<_> = recorded.iter().map(safety_key).collect();
    let pk: Vec<_> = replayed.iter().map(safety_key).collect();
    let mut rest = pk.clone();
    for k in &rk {
        match rest.iter().position(|x| x == k) {
            Some(i) => {
                rest.remove(i);
                d.compared += 1;
            }
            None => d.missing += 1,
        }
    }
    d.extra = rest.len() as u64;
    if let Some(i) = (0..rk.len().max(pk.len())).find(|&i| rk.get(i) != pk.get(i)) {
        d.differing = d.missing.max(d.extra).max(1);
        let (e, what) = match (recorded.get(i), replayed.get(i)) {
            (Some(r), Some(_)) => (r, "a different event"),
            (Some(r), None) => (r, "recorded, not replayed"),
            (None, Some(p)) => (p, "replayed, not recorded"),
            (None, None) => unreachable!("i is below one of the lengths"),
        };
        let p = replayed.get(i).map_or(String::new(), |p| {
            format!(
                " (replayed: {} -> {}, {})",
                arm_state::name(p.from),
                arm_state::name(p.to),
                reason::name(p.reason)
            )
        });
        d.first = Some((
            e.stamp.seq,
            time_of(&e.stamp),
            format!(
                "{what}: {} -> {}, {}{p}",
                arm_state::name(e.from),
                arm_state::name(e.to),
                reason::name(e.reason)
            ),
        ));
    }
    d
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_changed_field_is_named_and_measured() {
        let a = State {
            theta: 1.0,
            theta_ddot: f64::NAN,
            ..Default::default()
        };
        let mut b = a;
        assert!(diff_one(&a, &b).is_none(), "NaN is NaN, the rest the same");
        b.phi_dot = 0.25;
        let (first, largest) = diff_one(&a, &b).unwrap();
        assert_eq!(first, "phi_dot");
        assert_eq!(largest, Some(("phi_dot".to_string(), 0.25)));
        let recorded = [a];
        let d = per_frame("state", &recorded, &[b], |s| s.stamp, &|_| 0.0);
        assert_eq!((d.compared, d.differing, d.missing, d.extra), (1, 1, 0, 0));
        let d = per_frame("state", &recorded, &[], |s| s.stamp, &|_| 0.0);
        assert_eq!(d.missing, 1);
        assert!(!d.identical());
    }
}
