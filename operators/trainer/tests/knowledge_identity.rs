//! f_S keeps a component's identity (issue 21, item 6): a component untouched by a birth keeps
//! its embedding vector bit for bit, although the birth's reorder by size moves it to another
//! position and the cut to the policy's table drops another component; f_S reads the table by
//! the component's slot, not its position.

use ndarray::{Array2, Axis, concatenate};
use rand::SeedableRng;
use rand::rngs::StdRng;
use stellar_knowledge::{KnowledgeConfig, KnowledgeSnapshot, KnowledgeSpace, SpaceKind};
use stellar_policy::knowledge_embed::KnowledgeEmbedding;
use stellar_policy::{DataSpec, KnowledgePrior, PolicyConfig, Variant};
use stellar_trainer::prior_tensors;
use tch::{Device, Tensor, nn};

fn blob(n: usize, centre: [f64; 3], seed: u64) -> Array2<f64> {
    use rand::Rng;
    let mut rng = StdRng::seed_from_u64(seed);
    Array2::from_shape_fn((n, 3), |(_, j)| {
        // A sum of uniforms: close enough to Gaussian noise of sd 0.3.
        let u: f64 = (0..12).map(|_| rng.random::<f64>()).sum::<f64>() - 6.0;
        centre[j] + 0.3 * u
    })
}

fn nearest(s: &KnowledgeSnapshot, c: [f64; 3]) -> usize {
    let d = |m: &Vec<f64>| m.iter().zip(c).map(|(a, b)| (a - b).powi(2)).sum::<f64>();
    (0..s.k)
        .min_by(|&a, &b| d(&s.means[a]).total_cmp(&d(&s.means[b])))
        .expect("k >= 1")
}

fn rows(t: &Tensor) -> Vec<Vec<f32>> {
    (0..t.size()[0])
        .map(|i| Vec::<f32>::try_from(t.get(i)).expect("f32 row"))
        .collect()
}

#[test]
fn a_component_untouched_by_a_birth_keeps_its_embedding_bit_for_bit() {
    let data = DataSpec {
        action_dim: 4,
        proprio_dim: 6,
        cameras: Vec::new(),
    };
    let mut cfg = PolicyConfig::cpu_small(data, Variant::TStellar);
    cfg.vae.latent_dim = 3;
    cfg.knowledge.max_components = 3;
    cfg.knowledge.top_k = 2;
    let table_rows = cfg.knowledge.max_components as usize;
    let vs = nn::VarStore::new(Device::Cpu);
    let ke = KnowledgeEmbedding::new(&(vs.root() / "know"), &cfg, 1);

    let kcfg = KnowledgeConfig {
        birth_threshold: Some(10),
        ..KnowledgeConfig::default()
    };
    let mut space = KnowledgeSpace::new(kcfg, 3, SpaceKind::Tasks)
        .expect("space")
        .with_slots(table_rows);
    let (a, b, c, e) = (
        [0.0, 0.0, 0.0],
        [8.0, 0.0, 0.0],
        [0.0, 8.0, 8.0],
        [-8.0, -8.0, 0.0],
    );
    let x = concatenate(
        Axis(0),
        &[
            blob(90, a, 1).view(),
            blob(60, b, 2).view(),
            blob(40, c, 3).view(),
        ],
    )
    .expect("rows");
    space.update(0, 5, x.view(), None).expect("task 0");
    let s1 = space.memo().snapshot().expect("fitted");
    assert_eq!(s1.k, 3, "{:?}", s1.counts);
    let p1 = prior_tensors(&s1, table_rows, Device::Cpu).expect("prior");
    let e1 = rows(&ke.component_embeddings(0, &p1));
    let t1 = s1.for_table(table_rows);

    // Task 1 is the heaviest by far: born, moved first by the reorder, and C, the lightest,
    // is cut from the 3-row table.
    space
        .update(1, 6, blob(400, e, 4).view(), None)
        .expect("task 1");
    let s2 = space.memo().snapshot().expect("fitted");
    assert_eq!(s2.k, 4, "{:?}", s2.counts);
    assert_eq!(nearest(&s2, e), 0, "the reorder moved the newborn first");
    let p2 = prior_tensors(&s2, table_rows, Device::Cpu).expect("prior");
    assert_eq!(p2.num_components(), 3, "the table holds 3 of the 4");
    let e2 = rows(&ke.component_embeddings(0, &p2));
    let t2 = s2.for_table(table_rows);

    for centre in [a, b] {
        let (i1, i2) = (nearest(&t1, centre), nearest(&t2, centre));
        assert_eq!(t1.ids[i1], t2.ids[i2], "same component");
        assert_ne!(i1, i2, "the component moved");
        let same: Vec<u32> = e1[i1].iter().map(|v| v.to_bits()).collect();
        let now: Vec<u32> = e2[i2].iter().map(|v| v.to_bits()).collect();
        assert_eq!(same, now, "its embedding vector, bit for bit");
    }
    // The newborn took the slot the cut component freed, so it reads C's old row: the
    // table has only 3 rows. By position it would have read A's.
    let (c1, e2i) = (nearest(&t1, c), nearest(&t2, e));
    assert_eq!(t2.slots[e2i], t1.slots[c1]);
    let by_position = e1[0].clone();
    assert_ne!(e2[e2i], by_position, "not the row of the old position 0");
}
