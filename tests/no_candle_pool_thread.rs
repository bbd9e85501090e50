//! Regression test: the ETA perceptron's forward passes and the demand CNN's forecast
//! leave candle's own thread pool unstarted.
//!
//! candle-core 0.11.1 hands an element-wise operation of 64 Ki elements or more (a bias
//! added, a ReLU) to a thread pool of its own beside rayon's, whose threads spin 25 000
//! rounds after every operation before they sleep. At ten times the paper's city a tick's
//! legs (a few thousand rows, 64 wide) crossed the size and that pool's thread spun about
//! 2.8 s of the day's CPU on a machine whose two cores rayon already kept busy; the demand
//! CNN's second layer (32 maps of the 145 × 26 grid) crossed it at every forecast. The ETA
//! model now cuts a batch into passes below the size, and the CNN adds its biases and ReLUs
//! itself. The pool's threads are named `candle-bp-N`; this test is alone in its binary, so
//! no other test starts the pool meanwhile.

mod common;

#[cfg(target_os = "linux")]
#[test]
fn eta_passes_and_demand_forecasts_start_no_candle_thread_pool() {
    use candle_core::{DType, Device, Tensor};
    use movi_models::demand_cnn::DemandCnnModel;
    use movi_models::eta::{ELEMENTWISE_POOL_MIN, EtaModel};
    use std::path::Path;

    fn candle_pool_threads() -> usize {
        std::fs::read_dir("/proc/self/task")
            .expect("/proc/self/task on Linux")
            .filter_map(|t| std::fs::read_to_string(t.ok()?.path().join("comm")).ok())
            .filter(|name| name.starts_with("candle-bp"))
            .count()
    }

    let model = EtaModel::load(Path::new("assets/models/eta-synthetic.safetensors")).unwrap();
    // Five times the rows one uncut pass could take without reaching candle's pool.
    let n = 5 * ELEMENTWISE_POOL_MIN / 64;
    let rows = common::eta_rows(n);
    let minutes = model.predict_minutes(&rows).unwrap();
    assert_eq!(minutes.len(), n);
    assert!(minutes.iter().all(|m| m.is_finite()));
    assert_eq!(
        candle_pool_threads(),
        0,
        "an ETA batch of {n} rows started candle's element-wise thread pool"
    );
    let cnn =
        DemandCnnModel::load(Path::new("assets/models/demand-synthetic.safetensors")).unwrap();
    let cells = 145 * 26;
    let last: Vec<f32> = (0..cells).map(|i| (i % 7) as f32).collect();
    let before: Vec<f32> = (0..cells).map(|i| (i % 5) as f32).collect();
    let forecast = cnn.predict(&last, &before, [0.0, 1.0, 0.5, 0.5]).unwrap();
    assert_eq!(forecast.len(), cells);
    assert_eq!(
        candle_pool_threads(),
        0,
        "a demand forecast started candle's element-wise thread pool"
    );

    // The check can fail: one element-wise operation of an uncut pass's size starts the
    // pool wherever candle would use more than one thread.
    let wide = Tensor::zeros(n * 64, DType::F32, &Device::Cpu).unwrap();
    wide.relu().unwrap();
    // As candle counts them: CANDLE_NUM_THREADS if a positive number, else rayon's count.
    let candle_threads = std::env::var("CANDLE_NUM_THREADS")
        .ok()
        .and_then(|n| n.parse::<usize>().ok())
        .filter(|&n| n > 0)
        .unwrap_or_else(candle_core::utils::get_num_threads);
    if candle_threads > 1 {
        assert!(
            candle_pool_threads() > 0,
            "the pool's threads were not found"
        );
    } else {
        eprintln!("candle uses one thread here: its pool never starts, the check proves nothing");
    }
}
