//! `pcr-gpu report` and `pcr-gpu sweep`.
use super::*;

pub(super) fn report_cmd(
    runs: &[std::path::PathBuf],
    out: &std::path::Path,
    gifs: bool,
) -> Result<()> {
    let opts = pcr_gpu::report::ReportOptions { gifs };
    let s = pcr_gpu::report::report(runs, out, &opts)?;
    eprintln!(
        "{}: {} run(s) in {} group(s), {} skipped; {} PNG(s), {} GIF(s)",
        s.index.display(),
        s.runs,
        s.groups,
        s.skipped,
        s.pngs.len(),
        s.gifs.len()
    );
    Ok(())
}

pub(super) fn sweep_cmd(a: &SweepArgs) -> Result<()> {
    use pcr_gpu::sweep;
    let tasks = &a.tasks;
    let variants = &a.variants;
    let seeds = &a.seeds;
    let env_steps = a.env_steps;
    let out = a.out.as_deref();
    let obs = &a.obs;
    let sets = &a.sets;
    let backend = a.backend;
    let emit = a.emit;
    let jobs = a.jobs as usize;
    let slurm = sweep::SlurmOptions::parse(a.cpus_per_task.as_deref(), a.time.as_deref())?;
    let spec = sweep::Spec::parse(sweep::SpecArgs {
        tasks,
        variants,
        seeds,
        obs,
        env_steps,
        root: out,
        sets,
        backend: backend.map(backend_kind),
    })?;
    let exe = std::env::current_exe().context("locating the pcr-gpu executable")?;
    match emit {
        SweepEmit::Slurm => {
            let cwd = std::env::current_dir().context("reading the current directory")?;
            let path = sweep::write_slurm(&spec, &exe, &cwd, &slurm)?;
            eprintln!("{} runs -> {}", spec.grid().len(), path.display());
            println!("sbatch {}", path.display());
            Ok(())
        }
        SweepEmit::Local => {
            if a.cpus_per_task.is_some() || a.time.is_some() {
                eprintln!("note: --cpus-per-task and --time only matter for --emit slurm");
            }
            let stop = sweep::StopSweep::on_signals()?;
            let results = sweep::run_local(&spec, &exe, jobs, Some(&stop))?;
            let failed = results
                .iter()
                .filter(|(_, o)| !o.ok() && !o.stopped())
                .count();
            if failed > 0 {
                anyhow::bail!("{failed} of {} runs failed", results.len());
            }
            let stopped = results.iter().filter(|(_, o)| o.stopped()).count();
            if stopped > 0 {
                eprintln!(
                    "sweep stopped: {stopped} of {} runs stopped or not started; rerun the same command to go on",
                    results.len()
                );
                std::process::exit(pcr_gpu::train::STOPPED_EXIT);
            }
            Ok(())
        }
    }
}
