//! Prints the JSON header of a model file: `cargo run --release --example model_header FILE`.
fn main() -> mbns::Result<()> {
    let path = std::env::args().nth(1).unwrap_or_else(|| "model.mbns".into());
    let bytes = std::fs::read(&path).map_err(|e| mbns::Error::io(&path, e))?;
    let header = mbns::model::io::header_json(&bytes).map_err(|m| mbns::Error::bad_file(&path, m))?;
    println!("{header}");
    Ok(())
}
