//! Component identity for the policy's knowledge embedding (issue 21, item 6).
//!
//! memoVB's components have a position (their column in the responsibilities) that moves:
//! reorder-by-size permutes them, merges and deletes close the gap of the component removed,
//! births append. The policy's f_S = sum_{k in TopK(p)} p_k Embed(k) must not hand the
//! embedding a component learned to another one, so every component carries a stable id
//! (handed out once, never reused, kept through births, merges, deletes and reorders) and
//! [`ComponentSlots`] maps ids to rows ("slots") of the policy's embedding table, which has a
//! fixed number of rows: the heaviest components hold a slot, a component keeps its slot as
//! long as it stays among the heaviest, and a slot freed (its component merged away, deleted or
//! pushed out of the heaviest) is given to the next component that needs one, lowest first.
//! The snapshot carries each component's id and slot ([`crate::KnowledgeSnapshot::ids`],
//! [`crate::KnowledgeSnapshot::slots`]) and f_S indexes the table by slot.

use serde::{Deserialize, Serialize};

/// Which component holds which row of the policy's embedding table.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct ComponentSlots {
    /// Rows of the table (the policy's `knowledge.max_components`); None: unbounded, every
    /// component holds a slot.
    #[serde(default)]
    pub capacity: Option<usize>,
    /// `(component id, slot)` of every component holding a slot, sorted by id.
    #[serde(default)]
    pub held: Vec<(u64, usize)>,
}

impl ComponentSlots {
    /// An empty table of `capacity` rows (None: unbounded).
    pub fn new(capacity: Option<usize>) -> Self {
        Self {
            capacity,
            held: Vec::new(),
        }
    }

    /// The slot of component `id`, if it holds one.
    pub fn slot_of(&self, id: u64) -> Option<usize> {
        self.held
            .binary_search_by_key(&id, |&(i, _)| i)
            .ok()
            .map(|p| self.held[p].1)
    }

    /// Re-assigns the slots for the components `ids` (in their current order) with stick
    /// weights `weights`: the `capacity` heaviest (ties: the smaller id) hold a slot; one that
    /// held a slot keeps it; the others get the lowest free slots, heaviest first. Components
    /// that are gone or no longer among the heaviest free theirs. Returns each component's slot.
    pub fn assign(&mut self, ids: &[u64], weights: &[f64]) -> Vec<Option<usize>> {
        debug_assert_eq!(ids.len(), weights.len());
        let mut rank: Vec<usize> = (0..ids.len()).collect();
        rank.sort_by(|&a, &b| weights[b].total_cmp(&weights[a]).then(ids[a].cmp(&ids[b])));
        rank.truncate(self.capacity.unwrap_or(usize::MAX));
        let mut out = vec![None; ids.len()];
        let mut taken: Vec<bool> = Vec::new();
        let take = |s: usize, taken: &mut Vec<bool>| {
            if taken.len() <= s {
                taken.resize(s + 1, false);
            }
            taken[s] = true;
        };
        let cap = self.capacity.unwrap_or(usize::MAX);
        for &p in &rank {
            if let Some(s) = self.slot_of(ids[p]).filter(|&s| s < cap) {
                out[p] = Some(s);
                take(s, &mut taken);
            }
        }
        let mut next = 0;
        for &p in &rank {
            if out[p].is_none() {
                while taken.get(next).copied().unwrap_or(false) {
                    next += 1;
                }
                out[p] = Some(next);
                take(next, &mut taken);
            }
        }
        let mut held: Vec<(u64, usize)> = ids
            .iter()
            .zip(&out)
            .filter_map(|(&id, s)| s.map(|s| (id, s)))
            .collect();
        held.sort_unstable();
        self.held = held;
        out
    }

    /// The assignment of a knowledge space saved before components had ids: the `capacity`
    /// heaviest (by weight, ties by position) in their positional order take slots 0, 1, ...
    /// (what the policy's table rows meant then, so an old checkpoint's embedding keeps its
    /// meaning); `ids` are the positions' ids.
    pub fn assign_positional(&mut self, ids: &[u64], weights: &[f64]) -> Vec<Option<usize>> {
        let mut rank: Vec<usize> = (0..ids.len()).collect();
        rank.sort_by(|&a, &b| weights[b].total_cmp(&weights[a]).then(a.cmp(&b)));
        rank.truncate(self.capacity.unwrap_or(usize::MAX));
        rank.sort_unstable();
        let mut out = vec![None; ids.len()];
        for (s, &p) in rank.iter().enumerate() {
            out[p] = Some(s);
        }
        let mut held: Vec<(u64, usize)> =
            rank.iter().enumerate().map(|(s, &p)| (ids[p], s)).collect();
        held.sort_unstable();
        self.held = held;
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_component_keeps_its_slot_and_a_freed_slot_is_reused() {
        let mut t = ComponentSlots::new(Some(3));
        assert_eq!(
            t.assign(&[0, 1, 2], &[0.5, 0.3, 0.1]),
            vec![Some(0), Some(1), Some(2)]
        );
        // Reordered and a new heavy component 3: 2 is pushed out, 3 takes its slot.
        assert_eq!(
            t.assign(&[3, 1, 0, 2], &[0.6, 0.2, 0.15, 0.01]),
            vec![Some(2), Some(1), Some(0), None]
        );
        // 1 merged away: its slot 1 goes to 2, back among the heaviest.
        assert_eq!(
            t.assign(&[0, 3, 2], &[0.4, 0.3, 0.2]),
            vec![Some(0), Some(2), Some(1)]
        );
        assert_eq!(t.slot_of(2), Some(1));
        assert_eq!(t.slot_of(1), None);
    }

    #[test]
    fn positional_assignment_is_the_old_truncation() {
        let mut t = ComponentSlots::new(Some(2));
        assert_eq!(
            t.assign_positional(&[0, 1, 2], &[0.1, 0.5, 0.3]),
            vec![None, Some(0), Some(1)]
        );
        let mut u = ComponentSlots::new(None);
        assert_eq!(
            u.assign_positional(&[0, 1], &[0.1, 0.5]),
            vec![Some(0), Some(1)]
        );
    }
}
