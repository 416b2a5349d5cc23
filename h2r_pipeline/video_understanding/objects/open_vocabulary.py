"""Plain nouns for objects outside the catalogue, from the ImageNet-1k classes.

An ImageNet class name is often a kind of something (``water bottle``, ``coffee mug``,
``ballpoint``); a command wants the plain noun a person would say (``bottle``, ``mug``, ``pen``).
Only classes of things a hand moves on a table map to a noun; the rest (animals, vehicles,
buildings, clothes worn, scenes) are not objects a demonstration names and map to nothing.
Nouns are single words, so a phrase stays ``<colour> <noun>``.
"""

from __future__ import annotations

#: ImageNet-1k class name (torchvision's spelling) -> plain noun
IMAGENET_NOUNS: dict[str, str] = {
    # containers and tableware
    "water bottle": "bottle", "wine bottle": "bottle", "beer bottle": "bottle",
    "pop bottle": "bottle", "pill bottle": "bottle", "water jug": "jug", "whiskey jug": "jug",
    "milk can": "can", "beer glass": "glass", "goblet": "glass", "coffee mug": "mug",
    "cup": "cup", "measuring cup": "cup", "teapot": "teapot", "coffeepot": "pot",
    "Crock Pot": "pot", "Dutch oven": "pot", "caldron": "pot", "pot": "pot", "wok": "pan",
    "frying pan": "pan", "mixing bowl": "bowl", "soup bowl": "bowl", "plate": "plate",
    "tray": "tray", "bucket": "bucket", "pitcher": "jug", "vase": "vase", "beaker": "glass",
    "saltshaker": "shaker", "cocktail shaker": "shaker", "soap dispenser": "dispenser",
    "lotion": "bottle", "sunscreen": "bottle", "hair spray": "can", "perfume": "bottle",
    "carton": "box", "crate": "box", "packet": "packet", "envelope": "envelope",
    "shopping basket": "basket", "hamper": "basket", "pencil box": "box", "chest": "box",
    "plastic bag": "bag", "purse": "purse", "wallet": "wallet", "backpack": "bag",
    "mailbag": "bag", "piggy bank": "bank", "rain barrel": "barrel", "barrel": "barrel",
    "ashcan": "bin", "strainer": "strainer", "ladle": "ladle", "spatula": "spatula",
    "wooden spoon": "spoon", "corkscrew": "corkscrew", "can opener": "opener",
    "bottlecap": "cap", "lens cap": "cap", "thimble": "thimble",
    # tools and stationery
    "ballpoint": "pen", "fountain pen": "pen", "quill": "pen", "pencil sharpener": "sharpener",
    "rubber eraser": "eraser", "rule": "ruler", "notebook": "notebook", "binder": "binder",
    "paintbrush": "brush", "hammer": "hammer", "screwdriver": "screwdriver", "screw": "screw",
    "nail": "nail", "padlock": "lock", "combination lock": "lock", "scale": "scale",
    "letter opener": "knife", "cleaver": "knife", "hatchet": "axe", "plunger": "plunger",
    "broom": "broom", "swab": "mop", "shovel": "shovel", "safety pin": "pin",
    "matchstick": "match", "lighter": "lighter", "candle": "candle", "torch": "torch",
    "syringe": "syringe", "stethoscope": "stethoscope", "magnetic compass": "compass",
    "stopwatch": "stopwatch", "hourglass": "hourglass", "power drill": "drill",
    "chain saw": "saw", "iron": "iron", "hand blower": "dryer", "loupe": "magnifier",
    # electronics
    "mouse": "mouse", "computer keyboard": "keyboard", "space bar": "keyboard",
    "remote control": "remote", "cellular telephone": "phone", "dial telephone": "phone",
    "iPod": "player", "hand-held computer": "phone", "laptop": "laptop", "joystick": "joystick", "modem": "modem", "hard disc": "disk",
    "digital watch": "watch", "analog clock": "clock", "digital clock": "clock",
    "wall clock": "clock", "loudspeaker": "speaker", "microphone": "microphone",
    "cassette": "cassette", "radio": "radio", "table lamp": "lamp", "lampshade": "lamp",
    "switch": "switch", "reflex camera": "camera", "Polaroid camera": "camera",
    # textiles and soft things
    "pillow": "pillow", "quilt": "blanket", "bath towel": "towel", "dishrag": "cloth",
    "handkerchief": "cloth", "paper towel": "towel", "toilet tissue": "tissue",
    "sock": "sock", "mitten": "glove", "running shoe": "shoe", "sandal": "sandal",
    "Loafer": "shoe", "clog": "shoe", "cowboy hat": "hat", "sombrero": "hat",
    "teddy": "teddy", "necklace": "necklace", "sunglasses": "sunglasses",
    "sunglass": "sunglasses", "hair slide": "clip", "buckle": "buckle", "doormat": "mat",
    "prayer rug": "rug", "Band Aid": "plaster",
    # balls and toys
    "tennis ball": "ball", "golf ball": "ball", "ping-pong ball": "ball", "soccer ball": "ball",
    "baseball": "ball", "basketball": "ball", "croquet ball": "ball", "volleyball": "ball",
    "rugby ball": "ball", "football helmet": "helmet", "balloon": "balloon",
    "jigsaw puzzle": "puzzle", "maraca": "maraca", "puck": "puck", "dumbbell": "dumbbell",
    "pinwheel": "pinwheel", "whistle": "whistle", "harmonica": "harmonica",
    # food
    "Granny Smith": "apple", "orange": "orange", "lemon": "lemon", "banana": "banana",
    "strawberry": "strawberry", "pineapple": "pineapple", "pomegranate": "pomegranate",
    "fig": "fig", "custard apple": "fruit", "jackfruit": "fruit", "bell pepper": "pepper",
    "cucumber": "cucumber", "zucchini": "zucchini", "head cabbage": "cabbage",
    "broccoli": "broccoli", "cauliflower": "cauliflower", "mushroom": "mushroom",
    "corn": "corn", "ear": "corn", "acorn squash": "squash", "butternut squash": "squash",
    "spaghetti squash": "squash", "artichoke": "artichoke", "bagel": "bagel",
    "pretzel": "pretzel", "French loaf": "bread", "cheeseburger": "burger", "hotdog": "hotdog",
    "pizza": "pizza", "ice cream": "icecream", "ice lolly": "lolly", "trifle": "cake",
    "chocolate sauce": "sauce", "guacamole": "dip", "mashed potato": "potato",
    "meat loaf": "meat", "burrito": "burrito", "espresso": "coffee", "eggnog": "drink",
    "red wine": "wine",
}

#: every noun the open vocabulary can produce
OPEN_NOUNS: frozenset[str] = frozenset(IMAGENET_NOUNS.values())


def plain_noun(imagenet_class: str) -> str | None:
    """The plain noun of an ImageNet class name, or None for classes no command names."""
    return IMAGENET_NOUNS.get(imagenet_class)
