def main():
    print("ka")
