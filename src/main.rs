fn main() {
    std::process::exit(mbns::cli::main());
}
