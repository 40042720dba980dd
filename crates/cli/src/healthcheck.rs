//! `deft healthcheck`: ask a server's `grpc.health.v1.Health/Check`; exit 0 only when SERVING (for
//! container health checks), 1 otherwise, 2 on bad input.

use super::client::ClientArgs;
use std::process::ExitCode;
use std::time::Duration;

#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub client: ClientArgs,
    /// Service to check: `deft.v1.Planner`, or "" for the whole server.
    #[arg(long, default_value = "deft.v1.Planner")]
    pub service: String,
    /// Give up after this long (e.g. 2s, 500ms).
    #[arg(long, default_value = "3s", value_parser = super::client::parse_duration)]
    pub timeout: Duration,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    rt.block_on(async move {
        let check = async {
            let channel = args.client.connect().await?;
            let mut client = tonic_health::pb::health_client::HealthClient::new(channel);
            let resp = client
                .check(tonic_health::pb::HealthCheckRequest {
                    service: args.service.clone(),
                })
                .await?;
            anyhow::Ok(resp.into_inner().status)
        };
        match tokio::time::timeout(args.timeout, check).await {
            Ok(Ok(status)) => {
                let name = tonic_health::pb::health_check_response::ServingStatus::try_from(status)
                    .map(|s| s.as_str_name())
                    .unwrap_or("UNKNOWN_VALUE");
                println!("{name}");
                Ok(if name == "SERVING" {
                    ExitCode::SUCCESS
                } else {
                    ExitCode::from(1)
                })
            }
            Ok(Err(e)) => {
                // A failed connect already says the hint; a failed call does not.
                let text = {
                    let e: &(dyn std::error::Error + 'static) = e.as_ref();
                    deft_service::error::error_line(e)
                };
                let hint = args.client.hint();
                let hint = if text.contains(hint) { "" } else { hint };
                let why = format!("UNREACHABLE: {text}{hint}");
                println!("{why}");
                eprintln!("deft healthcheck: {why}");
                Ok(ExitCode::from(1))
            }
            Err(_) => {
                let why = format!(
                    "UNREACHABLE: no answer within {:?}{}",
                    args.timeout,
                    args.client.hint()
                );
                println!("{why}");
                eprintln!("deft healthcheck: {why}");
                Ok(ExitCode::from(1))
            }
        }
    })
}
