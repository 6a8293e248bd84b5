//! `wysiwyd-bench`: see the library's docs and `wysiwyd-bench --help`.
#![forbid(unsafe_code)]

use clap::Parser;

fn main() -> anyhow::Result<()> {
    let args = wysiwyd_bench::BenchArgs::parse();
    wysiwyd::cli::init_tracing_with("warn");
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build()?;
    if args.soak.soak_s.is_some() {
        return runtime.block_on(wysiwyd_bench::soak::run(args));
    }
    runtime.block_on(wysiwyd_bench::run(args)).map(|_| ())
}
