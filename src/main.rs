fn main() -> anyhow::Result<()> {
    host_sim::cli::run()
}
