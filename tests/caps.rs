//! The density caps as a user meets them, on real servers: a server started
//! with `--mdc-max-vertices 512 --ifst-max-points 2048` (`CoreConfig::caps`)
//! answers a large mask with up to 512 virtual points where the default
//! answers with up to 256, from the same bundled models, the model stages'
//! warm buckets follow the cap, and `/v1/info` says which caps are served.
//! With a density budget (`--density-budget-ms`) the cap a frame gets
//! follows the time it has.

mod common;

use common::*;
use std::sync::Arc;
use std::time::Duration;
use wysiwyd_core::config::CoreConfig;
use wysiwyd_core::contract::{Caps, MDC_BUCKETS};
use wysiwyd_core::core::Core;
use wysiwyd_proto as proto;

async fn servers_with(caps: Caps) -> (Arc<Core>, wysiwyd_server::Servers) {
    servers_on(CoreConfig { caps, ..test_config() }).await
}

async fn servers_on(config: CoreConfig) -> (Arc<Core>, wysiwyd_server::Servers) {
    let core = match Core::start(config).await {
        Ok(c) => Arc::new(c),
        Err(e) => panic!("Core::start failed: {e}"),
    };
    let any = "127.0.0.1:0".parse().unwrap();
    let servers = wysiwyd_server::start(core.clone(), any, any).await.unwrap();
    wait_ready(&core).await;
    (core, servers)
}

/// The car's virtual points (no edge trim, so one per lattice vertex).
async fn car_points(servers: &wysiwyd_server::Servers) -> (usize, proto::InstanceResult) {
    let mut f = synthetic_frame("caps");
    f.request.options.as_mut().unwrap().edge_trim_px = Some(0);
    let car_pixels = f.masks[0].1.pixel_count();
    let resp = grpc_client(servers).await.densify(f.request.clone()).await.unwrap().into_inner();
    check_response(&f, &resp);
    (car_pixels, resp.instances[0].clone())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_server_with_raised_caps_serves_more_points_per_instance() {
    let raised = Caps { ifst_points: 2048, mdc_vertices: 512 };
    let (default_core, default_servers) = servers_with(Caps::DEFAULT).await;
    let (raised_core, raised_servers) = servers_with(raised).await;

    let (pixels, small) = car_points(&default_servers).await;
    let (_, large) = car_points(&raised_servers).await;
    assert!(pixels > 2 * raised.mdc_vertices, "the car's mask ({pixels} px) no longer tests the cap");
    for car in [&small, &large] {
        assert_eq!(car.method, proto::Method::Wysiwyd as i32, "{car:?}");
        assert!(!car.abstained, "{car:?}");
    }
    let (small_n, large_n) = (small.virtual_count as usize, large.virtual_count as usize);
    assert!(small_n <= Caps::DEFAULT.mdc_vertices && small_n > Caps::DEFAULT.mdc_vertices / 2, "{small_n}");
    assert!(large_n <= raised.mdc_vertices && large_n > raised.mdc_vertices / 2, "{large_n}");
    assert!(large_n > small_n, "{large_n} vs {small_n}");

    // The MDCNet batcher of each warmed and serves the buckets up to its cap only.
    let buckets = |core: &Core| core.models()[1].buckets.to_vec();
    assert_eq!(buckets(&default_core).last(), Some(&Caps::DEFAULT.mdc_vertices));
    assert_eq!(buckets(&raised_core).last(), Some(&raised.mdc_vertices));
    assert!(buckets(&raised_core).len() < MDC_BUCKETS.len());

    // And /v1/info says what each serves.
    for (servers, caps) in [(&default_servers, Caps::DEFAULT), (&raised_servers, raised)] {
        let url = http_url(servers, "/v1/info");
        let info: serde_json::Value = reqwest::get(url).await.unwrap().json().await.unwrap();
        let sizes: Vec<_> = (0..2).map(|k| info["models"][k]["max_instance_size"].as_u64()).collect();
        assert_eq!(sizes, [Some(caps.ifst_points as u64), Some(caps.mdc_vertices as u64)], "{info}");
        assert!(info["density_budget_ms"].is_null(), "{info}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_density_budget_gives_a_frame_the_lattice_its_time_allows() {
    let raised = Caps { ifst_points: Caps::DEFAULT.ifst_points, mdc_vertices: 512 };
    // A minute is time enough for the raised cap on any machine; a
    // millisecond is over before IFST has run.
    let (_, roomy) =
        servers_on(CoreConfig { caps: raised, density_budget: Some(Duration::from_secs(60)), ..test_config() }).await;
    let (_, tight) =
        servers_on(CoreConfig { caps: raised, density_budget: Some(Duration::from_millis(1)), ..test_config() }).await;

    let (_, large) = car_points(&roomy).await;
    let (_, small) = car_points(&tight).await;
    let (large_n, small_n) = (large.virtual_count as usize, small.virtual_count as usize);
    assert!(large_n > Caps::DEFAULT.mdc_vertices && large_n <= raised.mdc_vertices, "{large_n}");
    assert!(small_n <= Caps::DEFAULT.mdc_vertices && small_n > Caps::DEFAULT.mdc_vertices / 2, "{small_n}");

    // /v1/info says the budget; the servers without one say null.
    let info: serde_json::Value = reqwest::get(http_url(&tight, "/v1/info")).await.unwrap().json().await.unwrap();
    assert_eq!(info["density_budget_ms"].as_u64(), Some(1), "{info}");

    // /metrics counts the frames by the cap they got.
    for (servers, cap) in [(&roomy, raised.mdc_vertices), (&tight, Caps::DEFAULT.mdc_vertices)] {
        let text = reqwest::get(http_url(servers, "/metrics")).await.unwrap().text().await.unwrap();
        let line = format!("wysiwyd_density_frames_total{{vertices=\"{cap}\"}} 1");
        assert!(text.lines().any(|l| l == line), "no {line:?} in\n{text}");
    }
}
