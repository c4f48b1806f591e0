"""Descriptions of each interaction kind, written the way InterHuman's annotators write
("one person ..., the other ..."). `TRAIN` texts are used for training; `HELD_OUT` texts are
paraphrases that no training text uses, for evaluating generalisation to new wording;
`VAL_PARAPHRASES` a second such set, for choosing how new wording is handled.
`{hand}` is replaced by "right" or "left".
"""

TRAIN = {
    "handshake": [
        "two people shake hands with their {hand} hands.",
        "one person reaches out a {hand} hand and the other person shakes it.",
        "the two people greet each other with a handshake.",
        "two persons stand face to face and shake {hand} hands.",
        "one person offers a handshake and the other accepts it firmly.",
        "they walk up to each other and exchange a friendly handshake.",
    ],
    "hug": [
        "two people hug each other.",
        "one person steps forward and embraces the other, who hugs back.",
        "the two people wrap their arms around each other in a warm hug.",
        "two persons approach and give each other a tight hug, then let go.",
        "they hold each other in an embrace for a moment.",
        "one person opens both arms and the other person walks into the hug.",
    ],
    "high_five": [
        "two people give each other a high five with their {hand} hands.",
        "one person raises a {hand} hand and the other slaps it in a high five.",
        "the two people celebrate with a high five.",
        "two persons lift their hands above their heads and clap them together.",
        "they meet each other's raised hand in a quick high five.",
        "one person holds a hand up high and the other gives a high five.",
    ],
    "wave": [
        "two people wave to each other from a distance.",
        "one person waves a {hand} hand at the other, who waves back.",
        "the two people greet each other by waving their hands.",
        "two persons standing apart raise their hands and wave hello.",
        "they say goodbye to each other with a wave.",
        "one person lifts a {hand} arm and waves, and the other person answers with a wave.",
    ],
    "bow": [
        "two people bow to each other.",
        "one person bows to the other, who bows back politely.",
        "the two people bend forward at the waist to greet each other.",
        "two persons face each other and make a respectful bow.",
        "they bow to each other with their arms at their sides.",
        "one person greets the other with a bow and the other returns it.",
    ],
    "push": [
        "one person pushes the other, who staggers backwards.",
        "one person shoves the other with both hands and the other steps back.",
        "a person pushes the other person's chest and the other is pushed away.",
        "one person walks forward and pushes the other, who retreats a few steps.",
        "one person pushes the other person away with both arms.",
        "the first person shoves the second person, who stumbles back.",
    ],
    "punch": [
        "one person punches the other in the abdomen with the {hand} fist.",
        "one person throws a {hand} punch towards the other's stomach and the other doubles over.",
        "a person hits the other person in the belly, who bends forward in pain.",
        "one person raises the fists and punches the other towards the abdomen.",
        "one person jabs the other's stomach and the other steps back.",
        "one person strikes the other in the gut with a {hand} punch.",
    ],
    "kick": [
        "one person kicks the other with the {hand} leg.",
        "one person lifts a {hand} foot and kicks towards the other, who blocks it.",
        "a person kicks at the other person, who steps back to avoid it.",
        "one person performs a front kick towards the other person.",
        "one person kicks the other's leg and the other flinches.",
        "one person raises a knee and kicks forward at the other.",
    ],
    "dance": [
        "two people hold hands and dance together.",
        "the two people dance in a circle while holding each other's hands.",
        "two persons join hands and sway from side to side as they dance.",
        "one person takes the other's hands and they turn around together.",
        "they dance slowly, holding both hands and turning.",
        "two people hold hands and move around each other in a dance.",
    ],
    "approach": [
        "two people walk towards each other and stop face to face.",
        "one person and the other person approach each other and stop.",
        "the two people walk up to each other from far away.",
        "two persons walk forward until they meet in the middle.",
        "they come closer to each other and stand still.",
        "two people walk towards each other and stop in front of each other.",
    ],
    "clap": [
        "two people clap their hands together.",
        "the two people play a clapping game, clapping their own hands and then each other's.",
        "two persons face each other and clap each other's palms.",
        "one person claps with the other person in a rhythm.",
        "they clap their hands and then press their palms against each other's.",
        "two people stand close and clap hands together twice.",
    ],
    "point": [
        "one person points at the other with the {hand} hand.",
        "one person points a finger at the other, who raises both hands.",
        "a person points at the other person, who looks surprised.",
        "one person extends a {hand} arm and points at the other person.",
        "one person accuses the other by pointing at them.",
        "one person points towards the other, and the other lifts the hands in defence.",
    ],
    "circle": [
        "two people circle each other in a fighting stance.",
        "the two people move around each other with their fists raised.",
        "two persons step sideways around each other, ready to fight.",
        "two boxers circle each other with their guards up.",
        "they keep their hands up and walk in a circle facing each other.",
        "two people face each other in a fighting pose and circle around.",
    ],
    "pat_shoulder": [
        "one person pats the other on the shoulder.",
        "one person puts a {hand} hand on the other's shoulder and pats it.",
        "a person taps the other person's shoulder a few times.",
        "one person comforts the other by patting the shoulder.",
        "one person reaches out and pats the other person's shoulder with the {hand} hand.",
        "one person gives the other an encouraging pat on the shoulder.",
    ],
    "hand_over": [
        "one person hands an object to the other.",
        "one person gives something to the other, who takes it with the {hand} hand.",
        "a person passes an item to the other person.",
        "one person holds out an object and the other person receives it.",
        "one person offers something in the {hand} hand and the other takes it.",
        "one person passes the other a small object, and the other brings it close.",
    ],
    "fist_bump": [
        "two people bump their fists together.",
        "one person holds out a {hand} fist and the other bumps it.",
        "the two people greet each other with a fist bump.",
        "two persons touch their fists in front of them.",
        "they give each other a quick fist bump.",
        "one person offers a fist bump and the other returns it.",
    ],
    "celebrate": [
        "two people raise their arms and celebrate together.",
        "the two people cheer with both arms in the air.",
        "two persons celebrate a victory by lifting their hands above their heads.",
        "one person throws both arms up and the other cheers too.",
        "they celebrate together, waving their raised arms.",
        "two people lift their arms high in joy, facing each other.",
    ],
}

HELD_OUT = {
    "handshake": ["a pair of people clasp {hand} hands in greeting.", "the two meet and shake on it."],
    "hug": ["two people squeeze each other in a big embrace.", "the pair embrace each other closely."],
    "high_five": ["the pair slap raised palms together.", "two people smack their raised hands together."],
    "wave": ["the pair signal hello to each other with raised hands.", "two people far apart wave at one another."],
    "bow": ["the pair lean forward to greet each other respectfully.", "two people bend their upper bodies towards each other in greeting."],
    "push": ["someone forcefully shoves the other person backwards.", "one pushes hard against the other's chest."],
    "punch": ["someone delivers a blow to the other's midsection.", "one hits the other hard in the stomach."],
    "kick": ["someone swings a leg at the other person.", "one sends a foot towards the other."],
    "dance": ["the pair twirl together hand in hand.", "holding hands, the two rotate together in a dance."],
    "approach": ["the pair move closer until they stand face to face.", "two people head towards one another and halt."],
    "clap": ["the pair slap their palms together in rhythm.", "two people strike each other's palms in a game."],
    "point": ["someone gestures at the other with an outstretched finger.", "one indicates the other with an extended arm."],
    "circle": ["the pair orbit each other with raised fists.", "two fighters move around one another, guarding."],
    "pat_shoulder": ["someone gently taps the other's shoulder in support.", "one softly slaps the other's shoulder twice."],
    "hand_over": ["someone gives the other person a thing.", "one passes over an item and the other grabs it."],
    "fist_bump": ["the pair knock their knuckles together.", "two people tap closed fists."],
    "celebrate": ["the pair cheer with hands thrown upwards.", "two people rejoice with their arms lifted."],
}

VAL_PARAPHRASES = {
    "handshake": ["the two grip each other's hand and shake it up and down.", "two people seal a deal with a handshake."],
    "hug": ["the two throw their arms around each other.", "two friends hold each other tight in their arms."],
    "high_five": ["the two jump to slap hands up high.", "two people hit their open hands together above their heads."],
    "wave": ["the two lift a hand and swing it side to side at each other.", "two people greet each other from afar by waving."],
    "bow": ["the two lower their heads and torsos to each other.", "two people show respect with a deep bow."],
    "push": ["someone thrusts both hands into the other and drives them back.", "the two stand close and one shoves the other away."],
    "punch": ["someone throws a fist into the other's belly.", "the first hits the second in the stomach with a fist."],
    "kick": ["someone lashes out with a foot at the other.", "the first lifts a leg and strikes at the second with a kick."],
    "dance": ["the two join hands and spin around each other.", "two people dance together hand in hand."],
    "approach": ["the two stroll towards each other and stop when they meet.", "two people close the distance and stand in front of each other."],
    "clap": ["the two tap their palms against each other's in a clapping game.", "two people clap their hands against each other's."],
    "point": ["someone aims a finger at the other person.", "the first stretches out an arm and points at the second."],
    "circle": ["the two fighters sidestep around each other, fists up.", "two people walk around one another with their guard raised."],
    "pat_shoulder": ["someone rests a hand on the other's shoulder and pats it.", "the first pats the second's shoulder kindly."],
    "hand_over": ["someone hands the other person an object, who takes it.", "the first passes something to the second."],
    "fist_bump": ["the two press their fists together.", "two people greet each other by touching fists."],
    "celebrate": ["the two throw their arms up in celebration.", "two people cheer, raising both hands high."],
}
"""Paraphrases of a second, independent wording, neither training texts nor `HELD_OUT`: the set on
which the handling of new wording is chosen (`--texts val_paraphrase`), so that `HELD_OUT` is
measured once, after choosing."""


def fill(template: str, hand: str) -> str:
    return template.replace("{hand}", hand)


def filled(table: dict[str, list[str]]) -> list[tuple[str, str]]:
    """(kind, text) of every template of a table, once, or once per hand where it names one."""
    return [(kind, fill(t, hand)) for kind, ts in table.items() for t in ts for hand in (("right", "left") if "{hand}" in t else ("right",))]


def training_texts() -> list[str]:
    """Every training phrasing the library's clips carry."""
    return [t for _, t in filled(TRAIN)]

