//! `sitecap monitor`: verdict changes as JSON lines on stdout, the summary on stderr.

pub fn run(a: monitor::MonitorRequest) -> anyhow::Result<std::process::ExitCode> {
    let models = super::replay::default_models();
    let commit = env!("SITECAP_GIT_COMMIT");
    let done = monitor::run(&a, &models, commit, &mut |c| println!("{}", c.json()))?;
    eprint!("{}", done.render());
    Ok(std::process::ExitCode::SUCCESS)
}
