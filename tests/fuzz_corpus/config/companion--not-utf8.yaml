name: ÿ
