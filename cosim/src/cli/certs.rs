//! `cosim certs`: a certificate authority and one certificate per node.

use anyhow::Result;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(clap::Args)]
pub struct CertsArgs {
    /// Folder to write ca.pem, ca.key and <node>.pem, <node>.key into.
    dir: PathBuf,
    /// Comma-separated names: each becomes a certificate's common name (what access control
    /// matches) and its file name.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "plant,observer,controller,recorder,trace,router"
    )]
    nodes: Vec<String>,
    /// Addresses or host names the certificates are valid for, besides localhost and
    /// 127.0.0.1: every address others dial (repeatable, or comma-separated).
    #[arg(long, value_delimiter = ',', value_name = "ADDR")]
    san: Vec<String>,
    /// Common name of a new CA.
    #[arg(long, default_value = "cosim CA")]
    ca_name: String,
}

pub fn run(args: &CertsArgs) -> Result<ExitCode> {
    let issued = cosim::certs::issue(&args.dir, &args.nodes, &args.san, &args.ca_name)?;
    let ca = if issued.created_ca {
        "new CA"
    } else {
        "kept CA"
    };
    say!("{ca} {}", issued.ca.display())?;
    for n in &issued.nodes {
        say!("certificate {}", n.display())?;
    }
    Ok(ExitCode::SUCCESS)
}
