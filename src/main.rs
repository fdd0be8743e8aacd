fn main() {
    println!("fishloc");
}
