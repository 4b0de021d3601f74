//! The same code path on CUDA. Ignored (reported so by the test runner) where the build found no
//! CUDA libtorch or no NVIDIA device (`cfg(has_cuda)`, set by build.rs).
mod common;

use stellar_policy::{DeviceSpec, Policy, StellarPolicy, Variant, checkpoint};
use tch::{Kind, Tensor};

#[test]
#[cfg_attr(
    not(has_cuda),
    ignore = "needs a CUDA device and a CUDA build of libtorch"
)]
fn cuda_train_step_sample_and_cross_device_checkpoint() {
    assert!(
        tch::Cuda::is_available(),
        "the build found CUDA, but torch sees no device"
    );
    tch::manual_seed(0);
    for v in [Variant::TStellar, Variant::TsStellar, Variant::Er] {
        let mut cfg = common::tiny_cfg(v);
        cfg.device = DeviceSpec::Cuda;
        let p = StellarPolicy::new(cfg.clone()).expect("builds on CUDA");
        assert!(p.device().is_cuda());
        let batch = common::random_batch(&cfg, 8);
        let (loss, d) = p.forward(&batch).expect("forward");
        loss.backward();
        assert!(d.total.is_finite());
        let grads: f64 = p
            .var_store()
            .trainable_variables()
            .iter()
            .map(|t| t.grad().abs().sum(Kind::Double).double_value(&[]))
            .sum();
        assert!(grads > 0.0 && grads.is_finite());
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("gpu.safetensors");
        checkpoint::save(&p, &path).expect("saves");
        let cpu = checkpoint::load(&path, Some(DeviceSpec::Cpu)).expect("loads on CPU");
        let sigma = Tensor::from_slice(&[0.1f32, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 40.0]);
        let mut eval = checkpoint::load(&path, None).expect("loads on CUDA");
        eval.set_training(false);
        let (cond_g, _) = tch::no_grad(|| eval.conditioning(&batch.obs, false)).expect("cond");
        let (cond_c, _) = tch::no_grad(|| cpu.conditioning(&batch.obs, false)).expect("cond");
        let x = Tensor::randn(
            [8, cfg.chunk, cfg.data.action_dim],
            (Kind::Float, tch::Device::Cpu),
        );
        let (dg, _) = tch::no_grad(|| {
            eval.head().denoise(
                &x.to_device(eval.device()),
                &sigma.to_device(eval.device()),
                &cond_g,
                false,
            )
        });
        let (dc, _) = tch::no_grad(|| cpu.head().denoise(&x, &sigma, &cond_c, false));
        let diff = common::max_abs_diff(&dg.to_device(tch::Device::Cpu), &dc);
        assert!(diff < 1e-3, "{v:?}: CUDA vs CPU denoiser differ by {diff}");
        let a = eval.predict_action_chunk(&batch.obs).expect("samples");
        assert_eq!(a.size(), [8, cfg.chunk, cfg.data.action_dim]);
    }
}
