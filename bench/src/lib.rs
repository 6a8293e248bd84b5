//! `wysiwyd-bench`: the load generator of the wysiwyd service.
//!
//! One run measures one or more endpoints (`--target`, each with its call
//! kinds or body formats) at every load level (closed-loop concurrency or
//! open-loop rate), prints a table as it goes and returns a [`Report`];
//! the model-only mode times IFST and MDCNet in-process on the same frames
//! so the service overhead can be stated. The README's "Performance"
//! section shows a run and its command.
#![forbid(unsafe_code)]

pub mod args;
pub mod capture;
pub mod conn;
pub mod inputs;
pub mod load;
pub mod models;
pub mod plot;
pub mod profile;
pub mod report;
pub mod schedule;
pub mod soak;
pub mod soak_check;
pub mod spawn;
pub mod target;
pub mod window;

pub use args::BenchArgs;
pub use report::Report;

use report::{Level, Machine, Overhead};
use std::sync::Arc;
use std::time::Duration;
use target::{Endpoint, GrpcMode, Target};
use window::{Plan, WindowSize};
use wysiwyd_core::infer::density;
use wysiwyd_core::Core;

fn plan(args: &BenchArgs) -> anyhow::Result<Plan> {
    if !(args.duration.is_finite() && args.duration > 0.0) {
        anyhow::bail!("--duration {}: give a positive number of seconds", args.duration);
    }
    if !(args.warmup.is_finite() && args.warmup >= 0.0) {
        anyhow::bail!("--warmup {}: give zero or more seconds", args.warmup);
    }
    let window = match args.requests {
        Some(0) => anyhow::bail!("--requests 0: a window needs at least one request"),
        Some(n) => WindowSize::Requests(n),
        None => WindowSize::Time(Duration::from_secs_f64(args.duration)),
    };
    Ok(Plan {
        warmup: Duration::from_secs_f64(args.warmup),
        window,
        stability_pct: args.stability_pct,
        max_windows: args.max_windows.max(1),
    })
}

fn grpc_modes(args: &BenchArgs) -> Vec<GrpcMode> {
    if !args.grpc_modes.is_empty() {
        args.grpc_modes.clone()
    } else if args.stream {
        vec![GrpcMode::Stream]
    } else {
        vec![GrpcMode::Unary]
    }
}

/// Runs everything the arguments ask for, printing as it goes, and writes
/// `--json`, `--csv` and `--plot`.
pub async fn run(args: BenchArgs) -> anyhow::Result<Report> {
    let plan = plan(&args)?;
    let mut machine = Machine::probe();
    let frames = inputs::load(&args)?;
    let describe = inputs::describe(&args, &frames);
    println!("frames: {describe}");
    println!(
        "machine: {} ({} cores), load average {}",
        machine.cpu,
        machine.cores,
        machine.load_avg_start.map_or("?".into(), |l| format!("{l:.2}"))
    );

    let mut targets = args.targets.iter().map(|t| Target::parse(t)).collect::<anyhow::Result<Vec<_>>>()?;
    if targets.is_empty() && args.spawn_server {
        targets.push(Target::parse("grpc://127.0.0.1:0")?);
    }
    let wants_load = !args.model_only;
    if wants_load && targets.is_empty() {
        anyhow::bail!("give --target grpc://host:port or http://host:port, --spawn-server, or --model-only");
    }
    let needs_models = args.model_only || args.overhead || !args.batch_sizes.is_empty() || args.profile_ops.is_some();
    let config = args.core.to_config(wysiwyd::cli::core_args::Density::Service);

    // The in-process service, when asked for; its core also serves the model-only mode.
    let mut spawned = None;
    if args.spawn_server && wants_load {
        let (servers, rewritten) = spawn::start(config.clone(), &targets).await?;
        targets = rewritten;
        spawned = Some(servers);
    }

    let mut levels = Vec::new();
    if wants_load {
        let method = wysiwyd::cli::output_args::parse_method(&args.method)?;
        if args.grpc_timeout && args.deadline_ms == 0 {
            anyhow::bail!("--grpc-timeout sets --deadline-ms as each call's deadline: give --deadline-ms too");
        }
        let call_timeout = args.grpc_timeout.then(|| Duration::from_millis(u64::from(args.deadline_ms)));
        let payloads = conn::Payloads::new(inputs::requests(&frames, method, &args), call_timeout);
        let timeout = Duration::from_secs_f64(args.connect_timeout_s.max(0.0));
        let credentials = args.credentials.load()?;
        for endpoint in target::endpoints(&targets, &grpc_modes(&args), &args.body) {
            let connect = load::Connect { timeout, credentials: &credentials };
            levels.extend(run_endpoint(&args, &plan, endpoint, payloads.clone(), connect).await?);
        }
    }

    let mut model_only = None;
    let mut batch_sizes = Vec::new();
    let mut op_profile = None;
    if needs_models {
        let owned;
        let core: &Core = match &spawned {
            Some(s) => s.core(),
            None => {
                owned = Core::start(config.clone()).await.map_err(|e| anyhow::anyhow!("{e}"))?;
                &owned
            }
        };
        let mut inputs = Vec::new();
        for f in &frames {
            let frame = f.to_frame(wysiwyd_core::frame::Options::default()).map_err(|e| anyhow::anyhow!("{e}"))?;
            inputs.push(capture::capture(core, &frame).await.map_err(|e| anyhow::anyhow!("{e}"))?);
        }
        if args.model_only || args.overhead {
            let m = models::model_only(core, &inputs, args.model_repeats).await?;
            println!(
                "model-only ({} frames x {} passes, {:.1} instances/frame): IFST {:.1} ms wall / {:.1} ms compute, MDCNet {:.1} / {:.1}, both {:.1} / {:.1} ms (mean batch {:.1} / {:.1})",
                m.frames, m.passes, m.instances_per_frame, m.ifst_wall_p50_ms, m.ifst_compute_p50_ms,
                m.mdcnet_wall_p50_ms, m.mdcnet_compute_p50_ms, m.model_wall_p50_ms, m.model_compute_p50_ms,
                m.ifst_mean_batch, m.mdcnet_mean_batch
            );
            model_only = Some(m);
        }
        if !args.batch_sizes.is_empty() {
            batch_sizes = models::batch_sizes(&config, &inputs, &args.batch_sizes, args.batch_repeats).await?;
            println!("model     bucket  batch  distinct  median ms  ms/instance");
            for b in &batch_sizes {
                println!(
                    "{:<8} {:>7} {:>6} {:>9} {:>10.2} {:>12.2}",
                    b.model, b.bucket, b.batch_size, b.distinct_instances, b.median_ms, b.per_instance_ms
                );
            }
        }
        if let Some(dir) = args.profile_ops.clone() {
            let (config, passes) = (config.clone(), args.profile_passes);
            let p = tokio::task::spawn_blocking(move || profile::op_profile(&config, &inputs, passes, &dir))
                .await
                .map_err(|e| anyhow::anyhow!("the profiling task failed: {e}"))??;
            profile::print(&p);
            op_profile = Some(p);
        }
    }
    if let Some(mut s) = spawned.take() {
        s.stop().await?;
    }

    // With a density budget the frames' lattices follow the time they had;
    // the model-only pass runs them all at the cap.
    let like_for_like = density::least(config.caps.mdc_vertices, config.density_budget) == config.caps.mdc_vertices;
    let overhead = model_only.as_ref().map(|m| overheads(&levels, m, like_for_like)).unwrap_or_default();
    for o in &overhead {
        println!(
            "service overhead ({} {}): end-to-end p50 {:.1} ms / model compute {:.1} ms = {:.2}x (over model wall {:.1} ms: {:.2}x)",
            o.transport, o.level, o.end_to_end_p50_ms, o.model_compute_p50_ms, o.ratio_over_compute,
            o.model_wall_p50_ms, o.ratio_over_model_wall
        );
        if !o.like_for_like {
            println!(
                "  not like for like: the density budget gave these frames {:.0} virtual points each, the model-only pass ran every lattice at --mdc-max-vertices {}; --density-budget-ms 0 compares the same work",
                o.virtual_per_frame, config.caps.mdc_vertices
            );
        }
    }
    machine.load_avg_end = report::load_avg();
    let report = Report {
        command: std::env::args().collect::<Vec<_>>().join(" "),
        machine,
        frames: describe,
        levels,
        model_only,
        overhead,
        batch_sizes,
        op_profile,
    };
    if let Some(p) = &args.json {
        report::write_json(p, &report)?;
        println!("wrote {}", p.display());
    }
    if let Some(p) = &args.csv {
        report::write_csv(p, &report.levels)?;
        println!("wrote {}", p.display());
    }
    if let Some(p) = &args.plot {
        let title = format!("wysiwyd on {} ({} cores): {}", report.machine.cpu, report.machine.cores, report.frames);
        plot::plot(p, &title, &report.levels)?;
        println!("wrote {}", p.display());
    }
    Ok(report)
}

/// Every level of one endpoint, printed as each finishes.
async fn run_endpoint(
    args: &BenchArgs,
    plan: &Plan,
    endpoint: Endpoint,
    payloads: Arc<conn::Payloads>,
    connect: load::Connect<'_>,
) -> anyhow::Result<Vec<Level>> {
    let name = endpoint.transport.name();
    let target = endpoint.target();
    println!("\n{name} -> {target}");
    println!("{}", report::TABLE_HEADER);
    let driver = load::Driver::new(endpoint, payloads, connect).await?;
    let mut out = Vec::new();
    if args.rate.is_empty() {
        let levels = if args.concurrency.is_empty() { vec![1] } else { args.concurrency.clone() };
        for c in levels {
            let m = driver.closed_loop(c, plan).await;
            let level = Level::new(name, target.clone(), Some(c.max(1)), None, &m, args.deadline_ms);
            println!("{}", report::table_row(&level));
            out.push(level);
        }
    } else {
        for &r in &args.rate {
            let m = driver.open_loop(r, args.arrivals, args.arrival_seed, args.max_in_flight, plan).await?;
            let level = Level::new(name, target.clone(), None, Some(r), &m, args.deadline_ms);
            println!("{}", report::table_row(&level));
            out.push(level);
        }
    }
    Ok(out)
}

/// Service overhead per endpoint, at its lightest level.
fn overheads(levels: &[Level], m: &models::ModelOnly, like_for_like: bool) -> Vec<Overhead> {
    let mut out: Vec<Overhead> = Vec::new();
    for l in levels {
        if out.iter().any(|o| o.transport == l.transport) {
            continue;
        }
        let lightest = levels.iter().filter(|x| x.transport == l.transport && x.p50_ms.is_finite()).min_by(|a, b| {
            let key = |x: &Level| x.concurrency.map(|c| c as f64).or(x.rate).unwrap_or(0.0);
            key(a).total_cmp(&key(b))
        });
        let Some(x) = lightest else { continue };
        out.push(Overhead {
            transport: x.transport,
            level: x.load_label(),
            end_to_end_p50_ms: x.p50_ms,
            model_compute_p50_ms: m.model_compute_p50_ms,
            model_wall_p50_ms: m.model_wall_p50_ms,
            ratio_over_compute: x.p50_ms / m.model_compute_p50_ms,
            ratio_over_model_wall: x.p50_ms / m.model_wall_p50_ms,
            like_for_like,
            virtual_per_frame: x.virtual_per_frame,
        });
    }
    out
}
