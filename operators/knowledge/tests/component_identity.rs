//! Component identity (issue 21, item 6): every component keeps its id and its slot in the
//! policy's embedding table through births, merges, deletes, reorders and the cut to the
//! table's size; checkpoints carry both; v1 states load with the positional slots of before.

use ndarray::{Array2, Axis, concatenate};
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand_distr::{Distribution, Normal};
use stellar_knowledge::{KnowledgeConfig, KnowledgeSnapshot, MemoVb};

/// `n` latents in 3-D around `centre` (sd 0.3).
fn blob(n: usize, centre: [f64; 3], seed: u64) -> Array2<f64> {
    let mut rng = StdRng::seed_from_u64(seed);
    let noise = Normal::new(0.0, 0.3).expect("sd > 0");
    Array2::from_shape_fn((n, 3), |(_, j)| centre[j] + noise.sample(&mut rng))
}

fn cfg() -> KnowledgeConfig {
    KnowledgeConfig {
        birth_threshold: Some(10),
        ..KnowledgeConfig::default()
    }
}

/// Position of the component whose mean is nearest `c`.
fn nearest(s: &KnowledgeSnapshot, c: [f64; 3]) -> usize {
    let d = |m: &Vec<f64>| m.iter().zip(c).map(|(a, b)| (a - b).powi(2)).sum::<f64>();
    (0..s.k)
        .min_by(|&a, &b| d(&s.means[a]).total_cmp(&d(&s.means[b])))
        .expect("k >= 1")
}

const A: [f64; 3] = [0.0, 0.0, 0.0];
const B: [f64; 3] = [8.0, 0.0, 0.0];
const C: [f64; 3] = [0.0, 8.0, 8.0];

#[test]
fn a_birth_and_a_reorder_leave_old_components_their_ids_and_slots() {
    let mut m = MemoVb::new(cfg(), 3).expect("engine");
    m.set_slot_capacity(Some(16));
    let x = concatenate(Axis(0), &[blob(60, A, 1).view(), blob(40, B, 2).view()]).expect("rows");
    m.warm_start(x.view()).expect("task 1");
    let s1 = m.snapshot().expect("fitted");
    assert_eq!(s1.k, 2, "two blobs, two components: {:?}", s1.counts);
    let (a1, b1) = (nearest(&s1, A), nearest(&s1, B));
    // The new task is the heaviest by far: the birth appends it, the reorder moves it first.
    m.warm_start(blob(300, C, 3).view()).expect("task 2");
    let s2 = m.snapshot().expect("fitted");
    assert_eq!(s2.k, 3, "{:?}", s2.counts);
    let (a2, b2, c2) = (nearest(&s2, A), nearest(&s2, B), nearest(&s2, C));
    assert_eq!(c2, 0, "the reorder by size put the new component first");
    assert_ne!((a1, b1), (a2, b2), "positions changed");
    assert_eq!(s2.ids[a2], s1.ids[a1], "A keeps its id");
    assert_eq!(s2.ids[b2], s1.ids[b1], "B keeps its id");
    assert_eq!(s2.slots[a2], s1.slots[a1], "A keeps its slot");
    assert_eq!(s2.slots[b2], s1.slots[b1], "B keeps its slot");
    assert!(
        !s1.ids.contains(&s2.ids[c2]),
        "the new component has a new id"
    );
    assert_eq!(s2.slots[c2], Some(2), "the lowest free slot");
    // What the policy's table reads: positions by slot, the same ids.
    let t = s2.for_table(16);
    assert_eq!(t.k, 3);
    assert_eq!(t.ids, s2.ids);
}

#[test]
fn the_cut_to_the_table_keeps_the_slots_of_the_components_that_stay() {
    let mut m = MemoVb::new(cfg(), 3).expect("engine");
    m.set_slot_capacity(Some(2));
    let x = concatenate(Axis(0), &[blob(80, A, 1).view(), blob(40, B, 2).view()]).expect("rows");
    m.warm_start(x.view()).expect("task 1");
    let s1 = m.snapshot().expect("fitted");
    let (a1, b1) = (nearest(&s1, A), nearest(&s1, B));
    assert_eq!((s1.slots[a1], s1.slots[b1]), (Some(0), Some(1)));
    // C outweighs B: B loses its slot, C takes it; A keeps slot 0.
    m.warm_start(blob(200, C, 3).view()).expect("task 2");
    let s2 = m.snapshot().expect("fitted");
    let (a2, b2, c2) = (nearest(&s2, A), nearest(&s2, B), nearest(&s2, C));
    assert_eq!(s2.ids[a2], s1.ids[a1]);
    assert_eq!(s2.slots[a2], Some(0), "A keeps its slot");
    assert_eq!(s2.slots[b2], None, "B is cut");
    assert_eq!(s2.slots[c2], Some(1), "C gets B's freed slot");
    let t = s2.for_table(2);
    assert_eq!(t.k, 2);
    let mut held: Vec<(u64, Option<usize>)> = t.ids.iter().copied().zip(t.slots.clone()).collect();
    held.sort_unstable();
    let mut want = vec![(s2.ids[a2], Some(0)), (s2.ids[c2], Some(1))];
    want.sort_unstable();
    assert_eq!(held, want);
    // The snapshot without slots falls back to the heaviest, in order, as before.
    let old = KnowledgeSnapshot {
        ids: Vec::new(),
        slots: Vec::new(),
        ..s2.clone()
    };
    let t_old = old.for_table(2);
    assert_eq!(t_old.weights, s2.heaviest(2).weights);
    assert_eq!(t_old.slots, vec![Some(0), Some(1)]);
}

#[test]
fn a_merge_keeps_one_of_the_two_ids_and_its_slot() {
    // Two batches fitted separately as two components of one blob: the merge joins them.
    let mut m = MemoVb::new(cfg(), 3).expect("engine");
    m.set_slot_capacity(Some(16));
    let x = blob(100, A, 4);
    let mut resp = Array2::zeros((100, 2));
    for i in 0..100 {
        resp[[i, i % 2]] = 1.0;
    }
    m.add_batch_with_resp(x.view(), resp.view()).expect("batch");
    let before = m.component_ids().to_vec();
    let slots = m.component_slots().to_vec();
    assert_eq!(before.len(), 2);
    let laps = m.run_laps().expect("laps");
    assert!(
        laps.iter()
            .flat_map(|l| &l.moves)
            .any(|mv| mv.starts_with("merge")),
        "{laps:?}"
    );
    assert_eq!(m.k(), 1);
    // One of the two goes on, with its id and its slot.
    let id = m.component_ids()[0];
    let was = before.iter().position(|&i| i == id).expect("an old id");
    assert_eq!(m.component_slots(), &[slots[was]]);
}

#[test]
fn checkpoints_carry_ids_and_slots_and_v1_states_load_positionally() {
    let mut m = MemoVb::new(cfg(), 3).expect("engine");
    m.set_slot_capacity(Some(16));
    let x = concatenate(Axis(0), &[blob(60, A, 1).view(), blob(40, B, 2).view()]).expect("rows");
    m.warm_start(x.view()).expect("task 1");
    m.warm_start(blob(300, C, 3).view()).expect("task 2");
    let state = m.to_state();
    let back = MemoVb::from_state(state.clone()).expect("restores");
    assert_eq!(back.snapshot(), m.snapshot());
    assert_eq!(back.component_slots(), m.component_slots());

    // A v1 state (written before ids): ids 0..K by position, slots the positional rows.
    let mut v1 = serde_json::to_value(&state).expect("json");
    let obj = v1.as_object_mut().expect("object");
    obj.insert("format".into(), "stellar-memovb-state-v1".into());
    for f in ["ids", "next_id", "slots"] {
        obj.remove(f);
    }
    let v1: stellar_knowledge::MemoVbState = serde_json::from_value(v1).expect("v1 parses");
    let mut old = MemoVb::from_state(v1).expect("v1 restores");
    old.set_slot_capacity(Some(2));
    let s = old.snapshot().expect("fitted");
    assert_eq!(s.ids, vec![0, 1, 2]);
    let heaviest = s.heaviest(2);
    let slotted = s.for_table(2);
    assert_eq!(
        slotted.means, heaviest.means,
        "the two heaviest, in position order"
    );
    assert_eq!(slotted.slots, vec![Some(0), Some(1)]);

    // A wrong format names what is read.
    let mut bad = state;
    bad.format = "stellar-memovb-state-v0".into();
    let err = MemoVb::from_state(bad).unwrap_err().to_string();
    assert!(err.contains("stellar-memovb-state-v2"), "{err}");
    assert!(err.contains("stellar-memovb-state-v1"), "{err}");
}
