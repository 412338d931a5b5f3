//! The REST request bodies, as the coordinator parses and checks them: a run request through
//! the scheduler's normalization (grid expansion, limits, trial names), a synth request, the
//! worker protocol's bodies.
#![no_main]
use nrgs_schemas::api::{
    Completion, Failure, Heartbeat, LeaseRequest, RegisterDataset, RegisterWorker, RunRequest,
    SynthDatasetRequest,
};

libfuzzer_sys::fuzz_target!(|bytes: &[u8]| {
    if let Ok(request) = serde_json::from_slice::<RunRequest>(bytes) {
        let scenes = ["scene_000".to_string(), "scene_001".to_string()];
        if let Ok(plan) = nrgs_coordinator::scheduler::normalize(&request, &scenes) {
            assert!(plan.trials.len() as u64 <= nrgs_schemas::limits::MAX_TRIALS_PER_RUN + 1);
        }
    }
    if let Ok(request) = serde_json::from_slice::<SynthDatasetRequest>(bytes) {
        let _ = request.params.validate();
    }
    let _ = serde_json::from_slice::<RegisterDataset>(bytes);
    let _ = serde_json::from_slice::<RegisterWorker>(bytes);
    let _ = serde_json::from_slice::<LeaseRequest>(bytes);
    let _ = serde_json::from_slice::<Heartbeat>(bytes);
    let _ = serde_json::from_slice::<Completion>(bytes);
    let _ = serde_json::from_slice::<Failure>(bytes);
});
